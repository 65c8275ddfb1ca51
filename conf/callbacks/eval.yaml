depth_metrics:
  _target_: mvsmamba.training.callbacks.DepthMetricsCallback
  thresholds: [1.0, 2.0, 4.0]
efficiency:
  _target_: mvsmamba.training.callbacks.EfficiencyCallback
  warmup: 1
rich_progress_bar:
  _target_: lightning.pytorch.callbacks.RichProgressBar
