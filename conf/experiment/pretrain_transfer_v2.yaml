# @package _global_
# The next pretraining recipe for transfer to real photographs (docs/pretrained.md, "The next recipe"):
# `python src/train.py experiment=pretrain_transfer_v2`; resume with `... ckpt_path=last`. pretrain_synthetic plus
#  * one network for two to many views: each step draws its number of source views, 1-4 (V = 2-5), so the same
#    weights serve a stereo pair and a multi-view set (one count per batch, from (seed, epoch, batch));
#  * scenes whose cameras keep clear of objects (camera_clearance: each view's depth range bounded by the
#    reference's; 0 would be the shipped network's version-1 scenes);
#  * 64 epochs of 400 samples (25,600 steps), sized for at most 6 hours of fitting on 2 CPU cores: about 3.8 h at
#    the 0.54 s a step of 2-5 views costs on average, 5.2 h even if every step cost a 5-view step's 0.73 s
#    (docs/pretrained.md, "The next recipe"); the learning rate halved at 65, 80 and 95 % of the run, as before.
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
  max_epochs: 64
  check_val_every_n_epoch: 8
model:
  scheduler:
    milestone_epochs: [42, 51, 61]
