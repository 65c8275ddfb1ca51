# shared weights: one Mamba block for the four DM directions (paper: 1.21 M)
defaults:
  - dm_sdm
shared: true
