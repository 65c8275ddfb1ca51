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
# before the first step, check every file the run will read (cached per file in the data folder; false: no
# check, a broken file is found when read)
check_files: true
# leave out the train/val samples that read a broken file, count them and log them once before the first step
# (false: a broken file stops the run, naming it)
skip_bad_samples: false
