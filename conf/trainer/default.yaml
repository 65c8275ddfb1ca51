# Every argument of Lightning's Trainer that a run may set, so that `trainer.<key>=...` works without Hydra's `+`
# (Hydra refuses `+` for a key declared here: drop it). null and the values not commented are Lightning's own
# defaults; logger and callbacks come from their config groups (tasks.build).
_target_: lightning.pytorch.trainer.Trainer
default_root_dir: ${paths.output_dir}
accelerator: auto
strategy: auto
devices: 1
num_nodes: 1
precision: 32-true
# how long: epochs, steps (-1: no limit), wall time ("00:12:00:00", DD:HH:MM:SS)
max_epochs: 15
min_epochs: null
max_steps: -1
min_steps: null
max_time: null
# batches per epoch of each loop: a fraction or a count (null: all)
limit_train_batches: null
limit_val_batches: null
limit_test_batches: null
limit_predict_batches: null
overfit_batches: 0.0
fast_dev_run: false
# validation: every epoch, or every val_check_interval training batches (a count) or fraction of an epoch
check_val_every_n_epoch: 1
val_check_interval: null
num_sanity_val_steps: 0
log_every_n_steps: 10
accumulate_grad_batches: 1
gradient_clip_val: null
gradient_clip_algorithm: null
deterministic: false
benchmark: null
inference_mode: true
use_distributed_sampler: true
sync_batchnorm: false
reload_dataloaders_every_n_epochs: 0
detect_anomaly: false
profiler: null
barebones: false
enable_checkpointing: null
enable_progress_bar: null
# tasks.build logs the network's parameter count; Lightning's summary would add "Total FLOPs: 0" (it counts FLOPs
# only for a module with an example input), true brings it back
enable_model_summary: false
# checkpoints are written to a temporary file, fsynced and renamed: a killed run never leaves a truncated one
plugins:
  - _target_: mvsmamba.training.checkpoint_io.AtomicCheckpointIO
