# placement: DM at s=0, one SDM shared by s=1,2,3 (paper: 1.31 M)
defaults:
  - dm_sdm
sdm_scales: [1, 2, 3]
