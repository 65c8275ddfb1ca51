# placement: DM at s=0,1,2, no SDM (paper: 1.21 M)
defaults:
  - dm_sdm
dm_scales: [0, 1, 2]
sdm_scales: []
