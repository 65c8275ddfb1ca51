# @package _global_
# What every debug config shares (as in the lightning-hydra-template): its own task folder, one process and no
# workers (breakpoints work), anomaly detection, debug-level logging of this package, no test after fitting.
task_name: debug
tags: [debug]
extras:
  ignore_warnings: false
  enforce_tags: false
trainer:
  max_epochs: 1
  accelerator: cpu
  devices: 1
  detect_anomaly: true
data:
  num_workers: 0
hydra:
  job_logging:
    root:
      level: INFO
    loggers:
      mvsmamba:
        level: DEBUG
test: false
