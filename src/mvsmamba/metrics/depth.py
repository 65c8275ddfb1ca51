"""Depth-map metrics accumulated over every valid pixel of a split: MAE, RMSE (mm) and precision at thresholds (%)."""
from __future__ import annotations

from typing import Sequence

import torch
from torchmetrics import Metric


class DepthMetrics(Metric):
    """Pixel-wise depth errors over all valid pixels seen (sums reduced across processes).

    update(depth (B, H, W), depth_gt (B, H, W), mask (B, H, W)); compute() -> {"mae", "rmse", "prec_1mm", ...}
    with MAE/RMSE in the depth unit (mm) and precision = % of valid pixels whose error is below the threshold.
    """

    full_state_update = False
    higher_is_better = False

    def __init__(self, thresholds: Sequence[float] = (1.0, 2.0, 4.0), **kwargs):
        super().__init__(**kwargs)
        self.thresholds = tuple(float(t) for t in thresholds)
        self.add_state("abs_error", default=torch.tensor(0.0, dtype=torch.float64), dist_reduce_fx="sum")
        self.add_state("sq_error", default=torch.tensor(0.0, dtype=torch.float64), dist_reduce_fx="sum")
        self.add_state("count", default=torch.tensor(0, dtype=torch.long), dist_reduce_fx="sum")
        self.add_state("within", default=torch.zeros(len(self.thresholds), dtype=torch.long), dist_reduce_fx="sum")

    def update(self, depth: torch.Tensor, depth_gt: torch.Tensor, mask: torch.Tensor) -> None:
        if depth.shape != depth_gt.shape or depth.shape != mask.shape:
            raise ValueError(f"depth {tuple(depth.shape)}, depth_gt {tuple(depth_gt.shape)} and mask "
                             f"{tuple(mask.shape)} must have one shape")
        error = (depth - depth_gt)[mask > 0.5].double().abs()
        # out of place: Lightning's evaluation loops run in inference mode, other hooks do not
        self.abs_error = self.abs_error + error.sum()
        self.sq_error = self.sq_error + (error * error).sum()
        self.count = self.count + error.numel()
        if self.thresholds:
            self.within = self.within + torch.stack([(error < t).sum() for t in self.thresholds])

    def compute(self) -> dict[str, torch.Tensor]:
        return metrics_from_sums(self.abs_error, self.sq_error, self.count, self.within, self.thresholds)


def metrics_from_sums(abs_error: torch.Tensor, sq_error: torch.Tensor, count: torch.Tensor, within: torch.Tensor,
                      thresholds: Sequence[float]) -> dict[str, torch.Tensor]:
    """MAE, RMSE and precision (%) from the sums :class:`DepthMetrics` keeps (float32 values; NaN without pixels)."""
    n = count.clamp(min=1).double()
    result = {"mae": abs_error / n, "rmse": torch.sqrt(sq_error / n)}
    for t, k in zip(thresholds, within):
        result[f"prec_{t:g}mm"] = 100.0 * k.double() / n
    if count == 0:
        result = {k: torch.tensor(float("nan"), dtype=torch.float64) for k in result}
    return {k: v.float() for k, v in result.items()}
