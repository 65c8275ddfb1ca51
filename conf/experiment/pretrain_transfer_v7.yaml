# @package _global_
# The seventh pretraining recipe for transfer to real photographs (docs/recipes.md, "The seventh recipe"):
# `python src/train.py experiment=pretrain_transfer_v7`; resume with `... ckpt_path=last`. The fifth recipe with
# the view-count draw skewed toward many views: half the batches at 5 views (V = 5), the rest spread over 2-4, so
# the network keeps the fine precision that 5-view training buys while still seeing stereo pairs.
defaults:
  - pretrain_transfer_v5
  - _self_
task_name: pretrain_transfer_v7
tags: [pretrain, transfer, views_1_to_4_weighted, from_scratch]
data:
  train_options:
    source_views: {min: 1, max: 4, weights: [1, 1, 1, 3]}
