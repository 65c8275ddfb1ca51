"""Lightning callbacks of the platform."""
from mvsmamba.callbacks.efficiency import EfficiencyCallback
from mvsmamba.callbacks.metrics import DepthMetricsCallback

__all__ = ["DepthMetricsCallback", "EfficiencyCallback"]
