# @package _global_
# A few batches of each loop for a couple of epochs: the whole schedule (epochs, validation, checkpoints, resume)
# in a minute. `python src/train.py debug=limit`
defaults:
  - default
trainer:
  max_epochs: 2
  limit_train_batches: 3
  limit_val_batches: 2
  limit_test_batches: 2
test: true
