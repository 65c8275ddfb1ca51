# EfficientVMamba's skip scan inside the DM module (paper: 1.31 M)
defaults:
  - dm_sdm
scan: evmamba
