# DTU test set in the MVSNet evaluation layout ({scan}/images, {scan}/cams, {scan}/pair.txt) as the authors test
# MVSMamba: 5 views of 1200x1600 resized into the bound 864x1152 -> 832x1152, depth range [425, 931.15].
# data=dtu_test_highres: the bound 1200x1600 -> 1152x1600 (MVSMamba*). docs/evaluation.md has the whole protocol.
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
  # a bound (H, W), the authors' max_h, max_w: fit isotropically, then floor each side to a multiple of 64
  max_size: [864, 1152]
  # bilinear resampling and K scaled by the size ratios, as the authors' test loader
  interpolation: linear
  intrinsics: authors
  camera_set: cams
  num_depths: 192
  # DTU's 2-number depth line "425 2.5": the authors test on the last of their np.arange hypotheses,
  # [425, 425 + 2.5 * 1.06 * 191] = [425, 931.15] (training spans 192 intervals: 933.8)
  interval_scale: 1.06
  depth_end: arange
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
