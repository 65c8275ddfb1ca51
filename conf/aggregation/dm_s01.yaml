# placement: DM at s=0,1, no SDM (paper: 1.20 M)
defaults:
  - dm_sdm
dm_scales: [0, 1]
sdm_scales: []
