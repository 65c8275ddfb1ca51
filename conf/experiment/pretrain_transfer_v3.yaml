# @package _global_
# The third pretraining recipe for transfer to real photographs (docs/recipes.md, "The third recipe"):
# `python src/train.py experiment=pretrain_transfer_v3`; resume with `... ckpt_path=last`. The second recipe
# (view-count draw 1-4, cameras clear of objects, continuing the shipped network) at a fifth of its learning rate:
# the second recipe's 5e-4 bought fewer gross errors with fewer pixels within 1 %, and fusion keeps exactly those.
defaults:
  - pretrain_transfer_v2
  - _self_
task_name: pretrain_transfer_v3
tags: [pretrain, transfer, views_1_to_4, low_lr]
model:
  optimizer:
    lr: 0.0001
