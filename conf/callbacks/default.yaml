depth_metrics:
  _target_: mvsmamba.training.callbacks.DepthMetricsCallback
  thresholds: [1.0, 2.0, 4.0]
# the best epoch by validation MAE; epoch_003.ckpt is the third epoch's (epochs count from 1, as in the log lines)
model_checkpoint:
  _target_: mvsmamba.training.callbacks.epochs.EpochCheckpoint
  dirpath: ${paths.output_dir}/checkpoints
  filename: "epoch_{epoch:03d}"
  monitor: val/mae
  mode: min
  save_last: false
  auto_insert_metric_name: false
# checkpoints/last.ckpt after every epoch, whatever the metric did (what ckpt_path=last resumes). Lightning's
# save_last only refreshes last.ckpt when a new best was saved, which would resume from an older epoch.
last_checkpoint:
  _target_: lightning.pytorch.callbacks.ModelCheckpoint
  dirpath: ${paths.output_dir}/checkpoints
  filename: last
  monitor: null
  save_top_k: 1
  every_n_epochs: 1
  enable_version_counter: false
# SIGTERM / SIGUSR1 (SLURM pre-emption): save checkpoints/last.ckpt at the next batch boundary, then exit
preemption:
  _target_: mvsmamba.training.callbacks.PreemptionCheckpoint
efficiency:
  _target_: mvsmamba.training.callbacks.EfficiencyCallback
  warmup: 1
rich_progress_bar:
  _target_: mvsmamba.training.callbacks.epochs.EpochProgressBar
lr_monitor:
  _target_: lightning.pytorch.callbacks.LearningRateMonitor
  logging_interval: step
# validation image panels for loggers that show images (logger=wandb, tensorboard, many); nothing with csv
image_panels:
  _target_: mvsmamba.training.callbacks.images.ImagePanelCallback
  n_samples: 4
  every_n_epochs: 1
# where the output is not a terminal (SLURM, nohup, CI): a log line every 50 steps and at each epoch's end (step,
# loss, learning rate, validation metrics, time per step, ETA), in train.log too; the Rich bar on a terminal
progress_log:
  _target_: mvsmamba.training.callbacks.ProgressLog
  every_n_steps: 50
# when a fit ends: the learned confidence head, fitted on the validation scenes with the network frozen, so that
# last.ckpt emits a confidence that ranks its errors (docs/confidence.md); enabled: false keeps the training-free one
confidence_head:
  _target_: mvsmamba.training.callbacks.ConfidenceHeadFit
  views: [2, 3, 5]
  samples: 64
  pixels_per_view: 8192
  steps: 3000
  enabled: true
