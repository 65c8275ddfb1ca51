"""Depth metrics (torchmetrics, correct under DDP), the same metrics from per-view sums, per split or scene, and the
sparsification curve of a confidence (how well it ranks the errors)."""
from mvsmamba.metrics.depth import (RELATIVE_THRESHOLDS, SUM_STATES, DepthMetrics, metrics_from_sums,
                                    metrics_from_views, scene_metrics, view_sums)
from mvsmamba.metrics.sparsification import FRACTIONS, SparsificationMetric, sparsification

__all__ = ["FRACTIONS", "RELATIVE_THRESHOLDS", "SUM_STATES", "DepthMetrics", "SparsificationMetric",
           "metrics_from_sums", "metrics_from_views", "scene_metrics", "sparsification", "view_sums"]
