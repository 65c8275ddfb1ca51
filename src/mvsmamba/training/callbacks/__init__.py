"""Lightning callbacks of the platform."""
from mvsmamba.training.callbacks.efficiency import EfficiencyCallback
from mvsmamba.training.callbacks.metrics import DepthMetricsCallback
from mvsmamba.training.callbacks.preemption import PreemptionCheckpoint
from mvsmamba.training.callbacks.progress import ProgressLog

__all__ = ["DepthMetricsCallback", "EfficiencyCallback", "PreemptionCheckpoint", "ProgressLog"]
