# VMamba's cross scan inside the DM module (full resolution, four directions; paper: 1.31 M)
defaults:
  - dm_sdm
scan: vmamba
