run:
  dir: ${paths.log_dir}/${task_name}/runs/${now:%Y-%m-%d}_${now:%H-%M-%S}
sweep:
  dir: ${paths.log_dir}/${task_name}/multiruns/${now:%Y-%m-%d}_${now:%H-%M-%S}
  subdir: ${hydra.job.num}
job:
  chdir: false
callbacks:
  # a log folder that cannot be made is one line, not Hydra's traceback
  output_folder:
    _target_: mvsmamba.training.hydra_callbacks.OutputFolderCheck
