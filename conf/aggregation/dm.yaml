# w/o SDM = DM at s=0 only (paper: 1.15 M)
defaults:
  - dm_sdm
sdm_scales: []
