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
# training: leave out samples with broken files, count them and report per epoch (false: stop, naming the file)
skip_bad_samples: false
