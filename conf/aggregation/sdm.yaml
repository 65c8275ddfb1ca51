# w/o DM: SDM at s=1 only (paper: 1.15 M)
defaults:
  - dm_sdm
dm_scales: []
