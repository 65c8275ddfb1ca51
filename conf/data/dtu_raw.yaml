# High-resolution DTU training (the paper's MVSMamba*): Rectified_raw (1200x1600) and Depths_raw centre-cropped to
# 1024x1280, intrinsics doubled. Same folder as data=dtu.
defaults:
  - dtu
batch_size: 2
options:
  lights: [0, 1, 2, 3, 4, 5, 6]
  raw: true
  raw_crop: [1024, 1280]
