"""Networks: FPN, aggregation variants, cost volume, regularizer and the cascade."""
from mvsmamba.models.fpn import FeatureNet
from mvsmamba.models.mvsmamba import STAGES, MVSMambaNet

__all__ = ["FeatureNet", "MVSMambaNet", "STAGES"]
