# @package _global_
# The fifth pretraining recipe for transfer to real photographs (docs/recipes.md, "The fifth recipe"):
# `python src/train.py experiment=pretrain_transfer_v5`; resume with `... ckpt_path=last`. The first recipe
# (from an untrained network, 8,000 steps, Adam 1e-3) with the second recipe's two changes from the start:
#  * a drawn number of source views per batch, 1-4 (V = 2-5), so one network serves a pair and a multi-view set;
#  * scenes whose cameras keep clear of objects (camera_clearance 0.5).
# Continuing the first recipe's network with them (recipes 2-4) lost pixels within 1 % at every view count.
defaults:
  - pretrain_synthetic
  - _self_
task_name: pretrain_transfer_v5
tags: [pretrain, transfer, views_1_to_4, from_scratch]
data:
  train_options:
    source_views: {min: 1, max: 4}
  generator:
    camera_clearance: 0.5
