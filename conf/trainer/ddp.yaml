# Multi-GPU / multi-node data parallel (Lightning DDP): every GPU of every node, one process per GPU.
# Multi-node: trainer.num_nodes=N, launched with one task per GPU (SLURM: hydra/launcher=slurm with
# hydra.launcher.nodes=N hydra.launcher.tasks_per_node=<GPUs per node> hydra.launcher.gpus_per_node=<same>).
# The batch size is per GPU; metrics are summed over processes (the DepthMetrics states), so they do not change.
defaults:
  - default
accelerator: gpu
devices: -1
num_nodes: 1
strategy:
  _target_: lightning.pytorch.strategies.DDPStrategy
  find_unused_parameters: false
# BatchNorm statistics over the global batch (the FPN and the regularizers have BatchNorm; batch 1-2 per GPU)
sync_batchnorm: true
