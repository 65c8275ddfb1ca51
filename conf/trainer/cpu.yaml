# The CPU quickstart: a short schedule that fits in minutes on a 2-core machine.
defaults:
  - default
accelerator: cpu
max_epochs: 3
limit_train_batches: 100
limit_val_batches: 20
