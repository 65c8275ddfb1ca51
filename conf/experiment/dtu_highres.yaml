# @package _global_
# The paper's high-resolution DTU recipe (MVSMamba*): 5 views at 1024x1280 from the raw images, 10 epochs, Adam 1e-3
# halved at 6, 8, 9. `python src/train.py experiment=dtu_highres data.root=/data/dtu_training`
defaults:
  - override /data: dtu_raw
  - override /trainer: gpu
trainer:
  max_epochs: 10
model:
  scheduler:
    milestone_epochs: [6, 8, 9]
