_target_: lightning.pytorch.trainer.Trainer
default_root_dir: ${paths.output_dir}
max_epochs: 15
accelerator: auto
devices: 1
precision: 32-true
log_every_n_steps: 10
check_val_every_n_epoch: 1
deterministic: false
num_sanity_val_steps: 0
# checkpoints are written to a temporary file, fsynced and renamed: a killed run never leaves a truncated one
plugins:
  - _target_: mvsmamba.training.checkpoint_io.AtomicCheckpointIO
