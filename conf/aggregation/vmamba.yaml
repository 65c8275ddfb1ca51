# VMamba's cross scan inside the DM module (full resolution, four directions; paper: 1.31 M). Each token is visited
# in all four directions and each direction's block keeps it on its residual path, so the directions are averaged
# (summed, the reference would grow about fourfold per source it is refined with). overlap defaults to sum, the
# released merge, which every other scan keeps (each of their tokens is visited once) and which vmamba checkpoints
# written before this option record by omission.
defaults:
  - dm_sdm
scan: vmamba
overlap: mean
