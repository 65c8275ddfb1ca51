# @package _global_
# The second pretraining recipe for transfer to real photographs (docs/recipes.md, "The second recipe"):
# `python src/train.py experiment=pretrain_transfer_v2`; resume with `... ckpt_path=last`. It continues the shipped
# version-1 network (init_from: pretrained; 8,000 steps, 1 h 42 min) on pretrain_synthetic's scenes plus
#  * one network for two to many views: each step draws its number of source views, 1-4 (V = 2-5), so the same
#    weights serve a stereo pair and a multi-view set (one count per batch, from (seed, epoch, batch));
#  * scenes whose cameras keep clear of objects (camera_clearance: each view's depth range bounded by the
#    reference's; 0 would be the version-1 scenes);
#  * 12 epochs of 400 samples (4,800 steps, about 0.5 s each on 2 idle cores), Adam from 5e-4 after a 200-step
#    warm-up, halved at epochs 8, 10 and 11: the two recipes together fit in about 2.5 of the 6 hours allowed.
defaults:
  - pretrain_synthetic
  - _self_
task_name: pretrain_transfer_v2
tags: [pretrain, transfer, views_1_to_4]
init_from: pretrained
data:
  train_options:
    source_views: {min: 1, max: 4}
  generator:
    camera_clearance: 0.5
trainer:
  max_epochs: 12
  check_val_every_n_epoch: 4
model:
  optimizer:
    lr: 0.0005
  scheduler:
    milestone_epochs: [8, 10, 11]
    warmup_iters: 200
