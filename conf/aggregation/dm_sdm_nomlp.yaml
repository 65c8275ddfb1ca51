# w/o MLP: no MLP + LayerNorm in either module (paper: 1.24 M)
defaults:
  - dm_sdm
mlp: false
