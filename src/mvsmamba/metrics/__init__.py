"""Depth metrics (torchmetrics, correct under DDP)."""
from mvsmamba.metrics.depth import DepthMetrics, metrics_from_sums

__all__ = ["DepthMetrics", "metrics_from_sums"]
