# TransMVSNet's feature matching transformer (linear attention, (self, cross) x 4) on the 1/8 features, with its
# top-down pathway to the finer stages: 1.27 M parameters (1,265,788; the module 282,560).
_target_: mvsmamba.models.aggregation.fmt.FMTAggregation
_partial_: true
nhead: 8
d_ff: 128
num_layers: 8
