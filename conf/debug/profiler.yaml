# @package _global_
# One epoch under Lightning's simple profiler: time per hook, printed at the end and written to the run's folder
# (fit-profile.txt). `python src/train.py debug=profiler` (mvsmamba.tools.profile for operator-level figures)
defaults:
  - default
trainer:
  max_epochs: 1
  limit_train_batches: 10
  limit_val_batches: 2
  profiler:
    _target_: lightning.pytorch.profilers.SimpleProfiler
    dirpath: ${paths.output_dir}
    filename: profile
