# Weights & Biases: config, losses, metrics, learning rate, system stats, validation image panels.
# Online with credentials (`wandb login` or WANDB_API_KEY) and a reachable server, offline otherwise (runs saved
# under the run folder's wandb/ for `wandb sync`). A wandb failure mid-run is one warning; the run goes on.
# A multirun is one wandb group (the task, e.g. ablation_components), each job named by its overrides.
wandb:
  _target_: mvsmamba.training.loggers.wandb_logger
  project: mvsmamba
  save_dir: ${paths.output_dir}
  group: ${task_name}
  name: ${hydra:job.override_dirname}
  job_type: ${task_name}
  tags: []
  # online | offline | disabled; null: online when credentials and the server are there, else offline
  mode: null
