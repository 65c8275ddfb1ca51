# A folder of photographs -> COLMAP's poses through pycolmap (pip install -e ".[photos]"), cached in
# <root>/.mvsmamba/ (keyed by the photos and the SfM options; a rerun reuses it) -> depth for every registered
# photo, fusion, pictures and an index: `python src/eval.py ckpt_path=pretrained data=photos data.root=/my/photos`
# (docs/photos.md). A folder with images/ and a COLMAP sparse/ model skips SfM.
_target_: mvsmamba.data.datamodule.MVSDataModule
root: ???
dataset:
  _target_: mvsmamba.photos.dataset.PhotosDataset
  _partial_: true
train_scans: null
val_scans: null
test_scans: ["."]
# views per depth map (the reference and its best sources); fewer registered photos: all of them
n_views: 5
eval_n_views: ${eval.n_views}
batch_size: 1
eval_batch_size: 1
num_workers: 0
seed: ${seed}
options:
  max_size: 640         # longest side the network sees (the photo resized, then padded to multiples of 64)
  num_depths: 192
  scale: null           # scene units -> `unit` (e.g. 0.37); null: depth and points in SfM's arbitrary scene units
  unit: null            # the label of scaled depth, e.g. m
  known_distance: null  # [photo_a, photo_b, distance in `unit`]: the distance between two cameras sets the scale
  fallback_cache_dir: ${paths.data_dir}/photos_sfm   # where the SfM model goes when the photos' folder is read-only
  sfm:
    max_image_size: 1600      # longest side SIFT sees
    camera_model: SIMPLE_RADIAL   # per photo size; undistorted to PINHOLE for MVS
    matcher: auto             # exhaustive up to exhaustive_max photos, sequential (name order) beyond; or spatial (GPS)
    exhaustive_max: 40
    sequential_overlap: 10
    num_threads: -1           # every core
train_options: {}
eval_options: {}
generator: null
train_samples_per_epoch: null
skip_bad_samples: false
