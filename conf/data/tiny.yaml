# Tiny generated data for smoke tests and the test suite (debug=tiny uses it; combine it with any other debug
# config: `python src/train.py debug=fdr data=tiny`): one scan per split, 12 views at 64x64 under one light,
# 3 views per sample, 2 steps of 2 per epoch.
defaults:
  - synthetic
  - _self_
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
