# Weights & Biases: config, losses, metrics, learning rate, system stats, validation image panels.
# Online with credentials (`wandb login` or WANDB_API_KEY) and a reachable server, offline otherwise (runs saved
# under the run folder's wandb/ for `wandb sync`). A wandb failure mid-run is one warning; the run goes on.
# Runs are named by the overrides that define the experiment (paths, launcher, loggers left out), grouped by sweep
# (task and the sweep's date, e.g. ablation_components/2026-12-17_10-00-00) and tagged with the task, the
# aggregation and the run's tags=[...]. Give name/group to choose your own.
wandb:
  _target_: mvsmamba.training.loggers.wandb_logger
  project: mvsmamba
  save_dir: ${paths.output_dir}
  group: null
  name: null
  job_type: ${task_name}
  tags: ${tags}
  # online | offline | disabled; null: online when credentials and the server are there, else offline
  mode: null
