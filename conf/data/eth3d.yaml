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
# training: leave out samples with broken files, count them and report per epoch (false: stop, naming the file)
skip_bad_samples: false
