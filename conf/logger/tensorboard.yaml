# TensorBoard (pip install tensorboard): `tensorboard --logdir <run folder>/tensorboard`.
tensorboard:
  _target_: mvsmamba.training.loggers.tensorboard_logger
  save_dir: ${paths.output_dir}
  name: tensorboard
