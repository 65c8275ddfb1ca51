# ET-MVSNet's epipolar transformer on the sources' 1/8 encoder features (ablation "ET"). 1.09 M parameters (1,090,940).
_target_: mvsmamba.models.aggregation.et.EpipolarAggregation
_partial_: true
scale: 0
heads: 4
layers: 1
ffn: 256
dropout: 0.1
# line pairs as in ET-MVSNet's data loader, in 1/8-resolution pixels: slope floored to 0.1, intercept floored to 10
# (so a reference "line" is a band of such pixels), source pixels within line_width of the quantised line; no lines
# at all when a view pair has more than max_unique slopes or intercepts
slope_step: 0.1
intercept_step: 10.0
line_width: 1.0
max_unique: 500
