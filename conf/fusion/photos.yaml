# data=photos: the MVSNet/CasMVSNet filter (a relative depth test, whatever the scene's units) with what a handful
# of photos and the pretrained network give: a point is kept where its confidence is above 0.5 and 2 sources agree.
# On the rendered 6-photo scene of tests/photos (3 views per depth map): 49 % of the surface covered, median
# distance 1.9 % of the camera distance; at the standard 0.9 and 5 sources 0 points, at 0.9 and 2 sources 3.5 %.
defaults:
  - standard
  - _self_
confidence_threshold: 0.5
min_sources: 2
