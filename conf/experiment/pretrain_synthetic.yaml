# @package _global_
# Pretraining on domain-randomised synthetic scenes for transfer to real photographs, sized for a 2-core CPU
# (docs/pretrained.md): `python src/train.py experiment=pretrain_synthetic`; resume with `... ckpt_path=last`.
# One sample per step (scenes differ in image size), 5 views, 400 fresh samples per epoch, Adam 1e-3 after a
# 500-step warm-up, halved at epochs 16, 20 and 23; validation on held-out scenes every 4 epochs, the kept
# checkpoint chosen by the scale-free validation error (val/rel_mae, % of depth).
defaults:
  - override /data: synthetic_transfer
task_name: pretrain_synthetic
tags: [pretrain, transfer]
trainer:
  max_epochs: 24
  check_val_every_n_epoch: 4
model:
  scheduler:
    milestone_epochs: [16, 20, 23]
callbacks:
  model_checkpoint:
    monitor: val/rel_mae
