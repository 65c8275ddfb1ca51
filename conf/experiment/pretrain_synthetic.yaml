# @package _global_
# Pretraining on domain-randomised synthetic scenes for transfer to real photographs, sized for a 2-core CPU
# (docs/pretrained.md): `python src/train.py experiment=pretrain_synthetic`; resume with `... ckpt_path=last`.
# One sample per step (scenes differ in image size), 5 views, 400 fresh samples per epoch, 20 epochs (8,000
# steps at about 1 s each on 2 AVX2 cores: docs/pretrained.md), Adam 1e-3 after a 500-step warm-up, halved at
# epochs 13, 16 and 19; validation on held-out scenes every 4 epochs, the kept best checkpoint chosen by the
# scale-free validation error (val/rel_mae, % of depth).
defaults:
  - override /data: synthetic_transfer
task_name: pretrain_synthetic
tags: [pretrain, transfer]
trainer:
  max_epochs: 20
  check_val_every_n_epoch: 4
model:
  net:
    # scenes up to 14x as deep as near: without it a far estimate's next stage searches up to 6x beyond the range
    clamp_to_range: true
  scheduler:
    milestone_epochs: [13, 16, 19]
callbacks:
  model_checkpoint:
    monitor: val/rel_mae
