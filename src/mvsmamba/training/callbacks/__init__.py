"""Lightning callbacks of the platform."""
from mvsmamba.training.callbacks.efficiency import EfficiencyCallback
from mvsmamba.training.callbacks.metrics import DepthMetricsCallback
from mvsmamba.training.callbacks.preemption import PreemptionCheckpoint

__all__ = ["DepthMetricsCallback", "EfficiencyCallback", "PreemptionCheckpoint"]
