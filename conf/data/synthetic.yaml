# The embedded default: procedural scenes written in the DTU training layout on first use, read by the DTU reader.
_target_: mvsmamba.data.datamodule.MVSDataModule
root: ${paths.data_dir}/synthetic_dtu
dataset:
  _target_: mvsmamba.data.dtu.DTUTrainDataset
  _partial_: true
train_scans: [scan1, scan2, scan3, scan4, scan5, scan6]
val_scans: [scan7]
test_scans: [scan8, scan9]
n_views: 5
eval_n_views: ${eval.n_views}
batch_size: 2
eval_batch_size: 2
num_workers: 0
# a fresh random subset of the 6 x 49 x 7 training samples each epoch (80 steps at batch 2)
train_samples_per_epoch: 160
# before the first step, check every file the run will read (cached per file in the data folder; false: no
# check, a broken file is found when read)
check_files: true
# leave out the train/val samples that read a broken file, count them and log them once before the first step
# (false: a broken file stops the run, naming it)
skip_bad_samples: false
seed: ${seed}
options:
  lights: [0, 1, 2, 3, 4, 5, 6]
train_options:
  robust_training: true
  color_jitter: false
eval_options:
  lights: [3]
generator:
  _target_: mvsmamba.synthetic.SyntheticDTU
  image_size: [128, 192]
  n_views: 49
  lights: 7
  # sources listed per reference in pair.txt: 20, for testing at 21 views (DTU lists 10). Training draws from the
  # 10 best and testing takes the best, as before; fusion checks every source listed
  n_sources: 20
  seed: 0
