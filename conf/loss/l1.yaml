# L1 on the regressed depth at every stage (the loss ablation).
_target_: mvsmamba.models.losses.DepthL1Loss
stage_weights: [1.0, 1.0, 1.0, 1.0]
