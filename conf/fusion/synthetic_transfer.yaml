# data=synthetic_transfer: the photo data sets' fusion (fusion/colmap.yaml: the ranking confidence > 0.5, at least
# 3 sources within 1 px and 1 % of depth)
defaults:
  - colmap
  - _self_
