"""Lightning callbacks of the platform."""
from mvsmamba.callbacks.metrics import DepthMetricsCallback

__all__ = ["DepthMetricsCallback"]
