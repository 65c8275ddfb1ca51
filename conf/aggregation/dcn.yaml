# TransMVSNet's adaptive receptive-field heads (conv + 3 modulated deformable convs) as the four FPN output heads,
# replacing the FPN's plain output convs: 1.65 M parameters (1,647,480; the heads alone 700,604).
_target_: mvsmamba.models.aggregation.dcn.DeformableAggregation
_partial_: true
# kernel of each head's first conv, s = 0..3; TransMVSNet's coarsest head uses 1 (then 1,614,712 parameters)
first_kernels: [3, 3, 3, 3]
