"""Depth-map metrics accumulated over every valid pixel of a split: MAE, RMSE (mm) and precision at thresholds (%),
and the scale-free ones for data of arbitrary units: MAE relative to depth and precision at fractions of depth (%)."""
from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from typing import Any

import torch
from torchmetrics import Metric

#: fractions of the true depth for the relative precisions (1 % and 2 %)
RELATIVE_THRESHOLDS = (0.01, 0.02)
#: the per-view depth-error sums kept for a view (the states of :class:`DepthMetrics`)
SUM_STATES = ("abs_error", "sq_error", "count", "within", "rel_error", "within_rel")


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


def view_sums(depth: torch.Tensor, depth_gt: torch.Tensor, mask: torch.Tensor, thresholds: Sequence[float]) -> dict:
    """The depth-error sums of one view (H, W), as :class:`DepthMetrics` accumulates them."""
    metric = DepthMetrics(thresholds)
    metric.update(depth[None], depth_gt[None], mask[None])
    return {name: getattr(metric, name).tolist() for name in SUM_STATES}


def metrics_from_views(records: Iterable[Mapping[str, Any]], thresholds: Sequence[float]) -> dict[str, float]:
    """Depth metrics over views from their records' sums (added in the order given), as :class:`DepthMetrics`
    computes them over those pixels; {} when no view has ground truth."""
    with_sums = [record["sums"] for record in records if record.get("sums") is not None]
    if not with_sums:
        return {}
    totals = {name: torch.tensor(0.0, dtype=torch.float64) for name in ("abs_error", "sq_error", "rel_error")}
    count, within = torch.tensor(0, dtype=torch.long), torch.zeros(len(thresholds), dtype=torch.long)
    within_rel = torch.zeros(len(RELATIVE_THRESHOLDS), dtype=torch.long)
    # records written before the relative sums existed: those metrics are left out rather than made up
    relative = all("rel_error" in sums for sums in with_sums)
    for sums in with_sums:
        for name in ("abs_error", "sq_error", "rel_error") if relative else ("abs_error", "sq_error"):
            totals[name] = totals[name] + torch.tensor(sums[name], dtype=torch.float64)
        count = count + int(sums["count"])
        within = within + torch.tensor(sums["within"], dtype=torch.long)
        if relative:
            within_rel = within_rel + torch.tensor(sums["within_rel"], dtype=torch.long)
    values = metrics_from_sums(totals["abs_error"], totals["sq_error"], count, within, thresholds,
                               totals["rel_error"] if relative else None, within_rel, RELATIVE_THRESHOLDS)
    return {k: float(v) for k, v in values.items()}


def scene_metrics(keyed_records: Iterable[tuple[str, Mapping[str, Any]]],
                  thresholds: Sequence[float]) -> dict[str, dict[str, float]]:
    """Depth metrics per scene from ``(scene, view record)`` pairs, in the scenes' first-seen order, each with
    ``views`` and ``pixels`` (the valid pixels its metrics cover: the weights that pool scenes into the split's
    figures). Scenes without ground truth are left out."""
    by_scene: dict[str, list[Mapping[str, Any]]] = {}
    for scene, record in keyed_records:
        if record.get("sums") is not None:
            by_scene.setdefault(scene, []).append(record)
    return {scene: {**metrics_from_views(records, thresholds), "views": len(records),
                    "pixels": sum(int(r["sums"]["count"]) for r in records)}
            for scene, records in by_scene.items()}
