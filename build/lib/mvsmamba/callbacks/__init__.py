"""Lightning callbacks of the platform."""
from mvsmamba.callbacks.efficiency import EfficiencyCallback
from mvsmamba.callbacks.metrics import DepthMetricsCallback
from mvsmamba.callbacks.preemption import PreemptionCheckpoint

__all__ = ["DepthMetricsCallback", "EfficiencyCallback", "PreemptionCheckpoint"]
