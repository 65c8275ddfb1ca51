# @package _global_
# The next pretraining recipe for transfer to real photographs (docs/pretrained.md, "The next recipe"):
# `python src/train.py experiment=pretrain_transfer_v2`; resume with `... ckpt_path=last`. pretrain_synthetic plus
#  * one network for two to many views: each step draws its number of source views, 1-4 (V = 2-5), so the same
#    weights serve a stereo pair and a multi-view set (one count per batch, from (seed, epoch, batch));
#  * scenes whose cameras keep clear of objects (camera_clearance: each view's depth range bounded by the
#    reference's; 0 would be the shipped network's version-1 scenes);
#  * 40 epochs of 400 samples (16,000 steps), sized for at most 6 hours of fitting on 2 CPU cores (measured step
#    times in docs/pretrained.md), the learning rate halved at the same fractions of the run (65, 80, 95 %).
defaults:
  - pretrain_synthetic
  - _self_
task_name: pretrain_transfer_v2
tags: [pretrain, transfer, views_1_to_4]
data:
  train_options:
    source_views: {min: 1, max: 4}
  generator:
    camera_clearance: 0.5
trainer:
  max_epochs: 40
  check_val_every_n_epoch: 8
model:
  scheduler:
    milestone_epochs: [26, 32, 38]
