# @package _global_
# The paper's fine-tuning before Tanks-and-Temples: the DTU model on BlendedMVS, 11 views at 576x768, batch 2,
# 15 epochs, Adam 5e-4 halved at 6, 8, 10, 12. `python src/train.py experiment=blendedmvs_finetune
# data.root=/data/blendedmvs init_from=logs/train/runs/<dtu run>/checkpoints/last.ckpt`
defaults:
  - override /data: blendedmvs
  - override /trainer: gpu
trainer:
  max_epochs: 15
model:
  optimizer:
    lr: 0.0005
  scheduler:
    milestone_epochs: [6, 8, 10, 12]
