# DTU training set as MVSNet preprocesses it (Cameras/, Rectified/, Depths_raw/): 5 views at 512x640.
_target_: mvsmamba.data.datamodule.MVSDataModule
root: ???
dataset:
  _target_: mvsmamba.data.dtu.DTUTrainDataset
  _partial_: true
train_scans: ${pkg_path:data/lists/dtu/train.txt}
val_scans: ${pkg_path:data/lists/dtu/val.txt}
test_scans: ${pkg_path:data/lists/dtu/val.txt}
n_views: 5
eval_n_views: ${eval.n_views}
batch_size: 4
eval_batch_size: 1
num_workers: 4
seed: ${seed}
options:
  lights: [0, 1, 2, 3, 4, 5, 6]
train_options:
  robust_training: true
  color_jitter: true
eval_options: {}
generator: null
train_samples_per_epoch: null
# before the first step, check every file the run will read (cached per file in the data folder; false: no
# check, a broken file is found when read)
check_files: true
# leave out the train/val samples that read a broken file, count them and log them once before the first step
# (false: a broken file stops the run, naming it)
skip_bad_samples: false
