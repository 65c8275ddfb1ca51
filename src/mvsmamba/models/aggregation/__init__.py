"""Feature-aggregation variants; a config chooses one by ``_target_`` (conf/aggregation/)."""
from mvsmamba.models.aggregation.base import FeatureAggregation
from mvsmamba.models.aggregation.dcn import DeformableAggregation
from mvsmamba.models.aggregation.et import EpipolarAggregation
from mvsmamba.models.aggregation.fmt import FMTAggregation
from mvsmamba.models.aggregation.mamba import DMModule, MambaAggregation, SDMModule

__all__ = ["DMModule", "DeformableAggregation", "EpipolarAggregation", "FMTAggregation", "FeatureAggregation",
           "MambaAggregation", "SDMModule"]
