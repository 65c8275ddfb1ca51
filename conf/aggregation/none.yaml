# w/o aggregation: the plain FPN (0.98 M parameters in the full network).
_target_: mvsmamba.models.aggregation.FeatureAggregation
_partial_: true
