# ETH3D high-res training scenes in the MVSNet evaluation layout, as the paper tests (following MVSFormer++): 11
# views resized to exactly 1600x2432 (H, W), dynamic fusion with confidence 0.5 for every scene (conf/fusion/eth3d).
_target_: mvsmamba.data.datamodule.MVSDataModule
root: ???
dataset:
  _target_: mvsmamba.data.mvs_eval.ETH3DDataset
  _partial_: true
train_scans: null
val_scans: null
test_scans: ${pkg_path:data/lists/eth3d/train.txt}
n_views: 11
eval_n_views: ${eval.n_views}
batch_size: 1
eval_batch_size: 1
num_workers: 4
seed: ${seed}
options:
  max_size: null
  image_size: [1600, 2432]
  interpolation: linear
  intrinsics: authors
  camera_set: cams
  num_depths: 192
train_options: {}
eval_options: {}
generator: null
train_samples_per_epoch: null
# before the first step, check every file the run will read (cached per file in the data folder; false: no
# check, a broken file is found when read)
check_files: true
# leave out the train/val samples that read a broken file, count them and log them once before the first step
# (false: a broken file stops the run, naming it)
skip_bad_samples: false
