# CSV + TensorBoard + wandb at once.
defaults:
  - csv
  - tensorboard
  - wandb
