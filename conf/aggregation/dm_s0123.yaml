# placement: DM at s=0,1,2,3, no SDM (paper: 1.22 M)
defaults:
  - dm_sdm
dm_scales: [0, 1, 2, 3]
sdm_scales: []
