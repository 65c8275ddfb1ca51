"""Feature-aggregation variants, registered by name (see :data:`AGGREGATIONS`)."""
from mvsmamba.models.aggregation.base import AGGREGATIONS, FeatureAggregation, get_aggregation, register_aggregation
from mvsmamba.models.aggregation.dcn import DeformableAggregation
from mvsmamba.models.aggregation.et import EpipolarAggregation
from mvsmamba.models.aggregation.fmt import FMTAggregation
from mvsmamba.models.aggregation.mamba import DMModule, MambaAggregation, SDMModule

__all__ = ["AGGREGATIONS", "FeatureAggregation", "get_aggregation", "register_aggregation", "DMModule", "SDMModule",
           "MambaAggregation", "EpipolarAggregation",
           "DeformableAggregation", "FMTAggregation"]
