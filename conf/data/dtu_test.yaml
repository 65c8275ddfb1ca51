# DTU test set in the MVSNet evaluation layout ({scan}/images, {scan}/cams, {scan}/pair.txt), 1600x1200 images
# resized to fit 832x1152 (H, W; -> 832x1088); use options.max_size=[1152,1600] for the high-resolution protocol.
_target_: mvsmamba.data.datamodule.MVSDataModule
root: ???
dataset:
  _target_: mvsmamba.data.mvs_eval.DTUTestDataset
  _partial_: true
train_scans: null
val_scans: null
test_scans: ${pkg_path:data/lists/dtu/test.txt}
n_views: 5
eval_n_views: ${eval.n_views}
batch_size: 1
eval_batch_size: 1
num_workers: 4
seed: ${seed}
options:
  max_size: [832, 1152]
  camera_set: cams
  num_depths: 192
  # DTU's 2-number depth line "425 2.5": [425, 425 + 2.5 * 1.06 * 192] as in training (dtu.yaml's reader)
  interval_scale: 1.06
train_options: {}
eval_options: {}
generator: null
train_samples_per_epoch: null
# training: leave out samples with broken files, count them and report per epoch (false: stop, naming the file)
skip_bad_samples: false
