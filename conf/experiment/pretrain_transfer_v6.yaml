# @package _global_
# The sixth pretraining recipe for transfer to real photographs (docs/recipes.md, "The sixth recipe"): the fifth
# recipe's network (view-count draw 1-4 from the start, cameras clear of objects) continued at 5 views only, to win
# back the pixels within 1 % that fusion keeps. Give the fifth recipe's last checkpoint:
# `python src/train.py experiment=pretrain_transfer_v6 init_from=<pretrain_transfer_v5 run>/checkpoints/last.ckpt`;
# resume with `... ckpt_path=last`. 6 epochs of 400 samples (2,400 steps), Adam 1e-4 after a 100-step warm-up,
# halved at epochs 4 and 5.
defaults:
  - pretrain_synthetic
  - _self_
task_name: pretrain_transfer_v6
tags: [pretrain, transfer, views_1_to_4_then_5, continued]
init_from: ???
data:
  generator:
    camera_clearance: 0.5
trainer:
  max_epochs: 6
  check_val_every_n_epoch: 3
model:
  optimizer:
    lr: 0.0001
  scheduler:
    milestone_epochs: [4, 5]
    warmup_iters: 100
