# @package _global_
# Lightning's fast dev run: one training, one validation and one test batch, no checkpoints or loggers.
# `python src/train.py debug=fdr`
defaults:
  - default
trainer:
  fast_dev_run: true
callbacks:
  model_checkpoint: null
  last_checkpoint: null
test: true
