"""Depth-map metrics accumulated over every valid pixel of a split: MAE, RMSE (mm) and precision at thresholds (%),
and the scale-free ones for data of arbitrary units: MAE relative to depth and precision at fractions of depth (%)."""
from __future__ import annotations

from collections.abc import Sequence

import torch
from torchmetrics import Metric

#: fractions of the true depth for the relative precisions (1 % and 2 %)
RELATIVE_THRESHOLDS = (0.01, 0.02)


class DepthMetrics(Metric):
    """Pixel-wise depth errors over all valid pixels seen (sums reduced across processes).

    update(depth (B, H, W), depth_gt (B, H, W), mask (B, H, W)); compute() -> {"mae", "rmse", "prec_1mm", ...,
    "rel_mae", "prec_1pct", "prec_2pct"} with MAE/RMSE in the depth unit (mm), precision = % of valid pixels whose
    error is below the threshold, ``rel_mae`` = mean of |error| / true depth in %, ``prec_<k>pct`` = % of valid
    pixels whose error is below k % of their true depth (``relative_thresholds``, fractions).
    """

    full_state_update = False
    higher_is_better = False

    def __init__(self, thresholds: Sequence[float] = (1.0, 2.0, 4.0),
                 relative_thresholds: Sequence[float] = RELATIVE_THRESHOLDS, **kwargs):
        super().__init__(**kwargs)
        self.thresholds = tuple(float(t) for t in thresholds)
        self.relative_thresholds = tuple(float(t) for t in relative_thresholds)
        self.add_state("abs_error", default=torch.tensor(0.0, dtype=torch.float64), dist_reduce_fx="sum")
        self.add_state("sq_error", default=torch.tensor(0.0, dtype=torch.float64), dist_reduce_fx="sum")
        self.add_state("count", default=torch.tensor(0, dtype=torch.long), dist_reduce_fx="sum")
        self.add_state("within", default=torch.zeros(len(self.thresholds), dtype=torch.long), dist_reduce_fx="sum")
        self.add_state("rel_error", default=torch.tensor(0.0, dtype=torch.float64), dist_reduce_fx="sum")
        self.add_state("within_rel", default=torch.zeros(len(self.relative_thresholds), dtype=torch.long),
                       dist_reduce_fx="sum")

    def update(self, depth: torch.Tensor, depth_gt: torch.Tensor, mask: torch.Tensor) -> None:
        if depth.shape != depth_gt.shape or depth.shape != mask.shape:
            raise ValueError(f"depth {tuple(depth.shape)}, depth_gt {tuple(depth_gt.shape)} and mask "
                             f"{tuple(mask.shape)} must have one shape")
        valid = mask > 0.5
        error = (depth - depth_gt)[valid].double().abs()
        relative = error / depth_gt[valid].double().abs().clamp(min=1e-12)
        # out of place: Lightning's evaluation loops run in inference mode, other hooks do not
        self.abs_error = self.abs_error + error.sum()
        self.sq_error = self.sq_error + (error * error).sum()
        self.count = self.count + error.numel()
        if self.thresholds:
            self.within = self.within + torch.stack([(error < t).sum() for t in self.thresholds])
        self.rel_error = self.rel_error + relative.sum()
        if self.relative_thresholds:
            self.within_rel = self.within_rel + torch.stack([(relative < t).sum() for t in self.relative_thresholds])

    def compute(self) -> dict[str, torch.Tensor]:
        return metrics_from_sums(self.abs_error, self.sq_error, self.count, self.within, self.thresholds,
                                 self.rel_error, self.within_rel, self.relative_thresholds)


def metrics_from_sums(abs_error: torch.Tensor, sq_error: torch.Tensor, count: torch.Tensor, within: torch.Tensor,
                      thresholds: Sequence[float], rel_error: torch.Tensor | None = None,
                      within_rel: torch.Tensor | None = None,
                      relative_thresholds: Sequence[float] = ()) -> dict[str, torch.Tensor]:
    """MAE, RMSE and precision (%) from the sums :class:`DepthMetrics` keeps, and the relative metrics when their
    sums are given (float32 values; NaN without pixels)."""
    n = count.clamp(min=1).double()
    result = {"mae": abs_error / n, "rmse": torch.sqrt(sq_error / n)}
    for t, k in zip(thresholds, within):
        result[f"prec_{t:g}mm"] = 100.0 * k.double() / n
    if rel_error is not None:
        result["rel_mae"] = 100.0 * rel_error / n
        for t, k in zip(relative_thresholds, within_rel if within_rel is not None else []):
            result[f"prec_{100 * t:g}pct"] = 100.0 * k.double() / n
    if count == 0:
        result = {k: torch.tensor(float("nan"), dtype=torch.float64) for k in result}
    return {k: v.float() for k, v in result.items()}
