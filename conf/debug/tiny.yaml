# @package _global_
# The whole pipeline in seconds on a laptop CPU: generated data at 64x64 (one scan per split, 12 views, one light),
# 3 views per sample, one epoch of 2 steps. A smoke test before a long run, and the tests' shared configuration:
# `python src/train.py debug=tiny`, `python src/eval.py debug=tiny ckpt_path=...`.
defaults:
  - override /data: synthetic
data:
  train_scans: [scan1]
  val_scans: [scan2]
  test_scans: [scan2]
  n_views: 3
  batch_size: 2
  eval_batch_size: 2
  train_samples_per_epoch: 4
  options:
    lights: [0]
  eval_options:
    lights: [0]
  generator:
    image_size: [64, 64]
    n_views: 12
    lights: 1
trainer:
  max_epochs: 1
  enable_progress_bar: false
callbacks:
  rich_progress_bar: null
