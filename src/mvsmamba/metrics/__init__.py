"""Depth metrics (torchmetrics, correct under DDP), and the same metrics from per-view sums, per split or scene."""
from mvsmamba.metrics.depth import (RELATIVE_THRESHOLDS, SUM_STATES, DepthMetrics, metrics_from_sums,
                                    metrics_from_views, scene_metrics, view_sums)

__all__ = ["RELATIVE_THRESHOLDS", "SUM_STATES", "DepthMetrics", "metrics_from_sums", "metrics_from_views",
           "scene_metrics", "view_sums"]
