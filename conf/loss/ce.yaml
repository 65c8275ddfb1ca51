# Cross-entropy on the probability volume at every stage (the paper's loss).
_target_: mvsmamba.models.losses.DepthCrossEntropyLoss
stage_weights: [1.0, 1.0, 1.0, 1.0]
