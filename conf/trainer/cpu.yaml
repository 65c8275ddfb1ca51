# The CPU quickstart schedule: 3 short epochs (the synthetic data set sets the epoch length), minutes on 2 cores.
# Real DTU training uses trainer=gpu (or experiment=dtu), with the paper's 15 epochs.
defaults:
  - default
accelerator: cpu
max_epochs: 3
