# Domain-randomised procedural scenes for pretraining that transfers to real photographs, written in the low-res
# BlendedMVS layout on first use (mvsmamba.synthetic.transfer). Training scenes draw from the "train"
# setting; validation and test scenes from "heldout": other photographs and texture families, other geometry,
# other baselines. Scenes differ in image size (portrait and landscape), so batches hold one sample.
_target_: mvsmamba.data.datamodule.MVSDataModule
root: ${paths.data_dir}/synthetic_transfer
dataset:
  _target_: mvsmamba.data.blendedmvs.BlendedMVSDataset
  _partial_: true
train_scans: ${scene_names:train,400}
val_scans: ${scene_names:heldout,12}
test_scans: ${scene_names:heldout,24,12}
n_views: 5
eval_n_views: ${eval.n_views}
batch_size: 1
eval_batch_size: 1
num_workers: 0
seed: ${seed}
options:
  image_size: per_scene
train_options:
  robust_training: true
  n_candidates: 7
  depth_scale_range: [0.5, 2.0]
  color_jitter: true
  # source_views: {min: 1, max: 4} draws each training batch's number of source views (experiment=
  # pretrain_transfer_v5), uniformly or by weights, one per count ({min: 1, max: 4, weights: [1, 1, 1, 3]}: half
  # the batches at 4); absent: always n_views - 1, as the shipped network was trained
eval_options: {}
# 400 scenes x 8 views = 3,200 training samples; an epoch draws this many of them afresh
train_samples_per_epoch: 400
# before the first step, check every file the run will read (cached per file in the data folder; false: no
# check, a broken file is found when read)
check_files: true
# leave out the train/val samples that read a broken file, count them and log them once before the first step
# (false: a broken file stops the run, naming it)
skip_bad_samples: false
generator:
  _target_: mvsmamba.synthetic.transfer.SyntheticTransfer
  image_sizes: [[128, 192], [192, 128], [128, 256], [128, 128]]
  n_views: 8
  n_sources: 7
  seed: 0
  specular: true
  sensor: true
  # camera_clearance: 0.5 keeps every view's depth range within a bound of the reference's (experiment=
  # pretrain_transfer_v2); absent or 0: the version-1 scenes the shipped network was trained and tested on
