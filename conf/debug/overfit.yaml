# @package _global_
# Overfit the same two training batches (same references, in order, every epoch): the training loss must fall
# far, or something is broken.
# `python src/train.py debug=overfit`
defaults:
  - default
trainer:
  max_epochs: 20
  overfit_batches: 2
  check_val_every_n_epoch: 5
  log_every_n_steps: 1
