# Tanks-and-Temples in the MVSNet evaluation layout ({subset}/{scene}/images, cams_1, pair.txt, new_pair.txt), as the
# authors test: 21 views of 1920x1080 centre-cropped to 1920x1024 (cy -= 28), short-range cameras (cams_1) for both
# sets, the network's sources from new_pair.txt where it exists (fusion checks pair.txt's). The advanced set:
# test_scans=${pkg_path:data/lists/tanks/advanced.txt}.
_target_: mvsmamba.data.datamodule.MVSDataModule
root: ???
dataset:
  _target_: mvsmamba.data.mvs_eval.TanksDataset
  _partial_: true
train_scans: null
val_scans: null
test_scans: ${pkg_path:data/lists/tanks/intermediate.txt}
n_views: 21
eval_n_views: ${eval.n_views}
batch_size: 1
eval_batch_size: 1
num_workers: 4
seed: ${seed}
options:
  crop_size: [1024, 1920]
  max_size: null
  # one folder for every scene, or per subset, e.g. {intermediate: cams_1, advanced: cams}
  camera_set: cams_1
  # "auto": new_pair.txt (MVSFormer's 20 candidate sources) where it exists; "pair.txt": always pair.txt
  pair_file: auto
  num_depths: 192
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
