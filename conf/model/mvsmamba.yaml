# The LightningModule around MVSMambaNet. Numbers from the paper and the authors' released configuration.
_target_: mvsmamba.training.module.MVSMambaModule
net:
  _target_: mvsmamba.models.MVSMambaNet
  aggregation: ${aggregation}
  base_channels: 8
  num_hypotheses: [32, 16, 8, 4]
  interval_ratios: [2.0, 1.0, 1.0, 0.5]
  groups: [4, 4, 4, 4]
  regularizer_channels: 8
  attention_temperature: 2.0
  # true: every stage searches inside the given depth range only; false (the authors' code): a stage may search
  # beyond the far end, which matters only for wide ranges (experiment=pretrain_synthetic turns it on)
  clamp_to_range: false
loss: ${loss}
optimizer:
  _target_: torch.optim.Adam
  _partial_: true
  lr: 0.001
  weight_decay: 0.0
scheduler:
  _target_: mvsmamba.training.schedulers.warmup_multistep
  _partial_: true
  milestone_epochs: [10, 12, 14]
  gamma: 0.5
  warmup_iters: 500
  warmup_factor: 0.3333333333333333
# a step with a NaN/inf loss or gradient is skipped; this many in a row stop the run, naming the batch
max_nonfinite_in_a_row: 5
