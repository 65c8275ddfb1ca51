# Low-res BlendedMVS (blended_images/, rendered_depth_maps/, cams/): 11 views at 576x768, per-scene depth
# normalisation (nearest depth_min -> 100); used for fine-tuning before Tanks-and-Temples.
_target_: mvsmamba.data.datamodule.MVSDataModule
root: ???
dataset:
  _target_: mvsmamba.data.blendedmvs.BlendedMVSDataset
  _partial_: true
train_scans: ${pkg_path:data/lists/blendedmvs/train.txt}
val_scans: ${pkg_path:data/lists/blendedmvs/val.txt}
test_scans: ${pkg_path:data/lists/blendedmvs/val.txt}
n_views: 11
eval_n_views: ${eval.n_views}
batch_size: 2
eval_batch_size: 1
num_workers: 4
seed: ${seed}
options:
  image_size: [576, 768]  # (H, W) expected of the files; null accepts any multiple of 64
train_options:
  robust_training: true
  n_candidates: 10
  depth_scale_range: null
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
