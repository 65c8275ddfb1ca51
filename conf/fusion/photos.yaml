# data=photos: the MVSNet/CasMVSNet filter (a relative depth test, whatever the scene's units), with the sources a
# handful of photos has: a point is kept where 2 sources agree (a 5-view depth map has 4 sources)
defaults:
  - standard
  - _self_
min_sources: 2
