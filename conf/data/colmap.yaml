# A user's scene for inference: root/images + root/sparse (or sparse/0) from COLMAP (undistorted, pinhole), or
# root/images + root/cams/{stem}_cam.txt with known poses. "." = root itself is the one scene; list sub-folders
# of root instead to run several scenes.
_target_: mvsmamba.data.datamodule.MVSDataModule
root: ???
dataset:
  _target_: mvsmamba.data.colmap.ColmapDataset
  _partial_: true
train_scans: null
val_scans: null
test_scans: ["."]
n_views: 5
eval_n_views: ${eval.n_views}
batch_size: 1
eval_batch_size: 1
num_workers: 2
seed: ${seed}
options:
  max_size: 1600      # longest image side after resizing (then padded to multiples of 64); null keeps the size
  num_depths: 192     # known-pose cam files with a 2-number depth line: max = min + interval * num_depths
train_options: {}
eval_options: {}
generator: null
train_samples_per_epoch: null
# training: leave out samples with broken files, count them and report per epoch (false: stop, naming the file)
skip_bad_samples: false
