# @package _global_
# The paper's low-resolution DTU recipe: 5 views at 512x640, batch 4, 15 epochs, Adam 1e-3 halved at 10, 12, 14,
# linear warm-up over 500 iterations. `python src/train.py experiment=dtu data.root=/data/dtu_training trainer=gpu`
defaults:
  - override /data: dtu
  - override /trainer: gpu
trainer:
  max_epochs: 15
model:
  scheduler:
    milestone_epochs: [10, 12, 14]
