"""Depth metrics (torchmetrics, correct under DDP)."""
from mvsmamba.metrics.depth import DepthMetrics

__all__ = ["DepthMetrics"]
