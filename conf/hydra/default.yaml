# <date>_<time>_<id>, made at once by an exclusive mkdir (mvsmamba.utils.resolvers.run_folder): the id is the SLURM
# job (<array job>_<task> in an array) or 4 random hex digits, so two runs started in the same second (a SLURM
# array, a shell loop) never share a folder, nor do two sweeps
run:
  dir: ${run_folder:${paths.log_dir}/${task_name}/runs/${now:%Y-%m-%d}_${now:%H-%M-%S}}
sweep:
  dir: ${run_folder:${paths.log_dir}/${task_name}/multiruns/${now:%Y-%m-%d}_${now:%H-%M-%S}}
  subdir: ${hydra.job.num}
job:
  chdir: false
callbacks:
  # a log folder that cannot be made is one line, not Hydra's traceback
  output_folder:
    _target_: mvsmamba.training.hydra_callbacks.OutputFolderCheck
  # a sweep config (experiment=ablation/..., hparams_search=...) without -m is refused
  sweep_only:
    _target_: mvsmamba.training.hydra_callbacks.SweepOnly
  # a failed job is recorded and the sweep goes on; the failures are listed at the end (exit status 1)
  sweep_summary:
    _target_: mvsmamba.training.hydra_callbacks.SweepSummary
