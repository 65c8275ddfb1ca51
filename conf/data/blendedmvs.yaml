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
# training: leave out samples with broken files, count them and report per epoch (false: stop, naming the file)
skip_bad_samples: false
