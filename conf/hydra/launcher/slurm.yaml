# SLURM clusters through submitit: `python src/train.py -m experiment=ablation/... hydra/launcher=slurm
# hydra.launcher.partition=gpu trainer=gpu`. One job per sweep row; set what your cluster needs.
defaults:
  - submitit_slurm
timeout_min: 2880
nodes: 1
tasks_per_node: 1
gpus_per_node: 1
cpus_per_task: 8
mem_gb: 64
partition: null
signal_delay_s: 120
max_num_timeout: 3
