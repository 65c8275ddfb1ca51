"""Depth metrics (torchmetrics, correct under DDP)."""
from mvsmamba.metrics.depth import RELATIVE_THRESHOLDS, DepthMetrics, metrics_from_sums

__all__ = ["RELATIVE_THRESHOLDS", "DepthMetrics", "metrics_from_sums"]
