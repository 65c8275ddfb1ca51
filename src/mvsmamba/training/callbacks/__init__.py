"""Lightning callbacks of the platform."""
from mvsmamba.training.callbacks.confidence_head import ConfidenceHeadFit
from mvsmamba.training.callbacks.efficiency import EfficiencyCallback
from mvsmamba.training.callbacks.metrics import DepthMetricsCallback
from mvsmamba.training.callbacks.preemption import PreemptionCheckpoint
from mvsmamba.training.callbacks.progress import ProgressLog

__all__ = ["ConfidenceHeadFit", "DepthMetricsCallback", "EfficiencyCallback", "PreemptionCheckpoint", "ProgressLog"]
