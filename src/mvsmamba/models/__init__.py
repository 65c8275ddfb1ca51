"""Networks: FPN, aggregation variants, cost volume, regularizer and the cascade."""
from mvsmamba.models.fpn import FeatureNet
from mvsmamba.models.mvsmamba import MVSMambaNet
from mvsmamba.utils.stages import STAGES

__all__ = ["FeatureNet", "MVSMambaNet", "STAGES"]
