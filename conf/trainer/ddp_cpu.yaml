# DDP on the CPU: 2 processes talking over gloo (tests and debugging of multi-process code paths).
defaults:
  - cpu
devices: 2
num_nodes: 1
strategy:
  _target_: lightning.pytorch.strategies.DDPStrategy
  process_group_backend: gloo
  find_unused_parameters: false
sync_batchnorm: false
