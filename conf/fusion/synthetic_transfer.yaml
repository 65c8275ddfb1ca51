# data=synthetic_transfer: the MVSNet/CasMVSNet filter (a relative depth test, whatever the scene's units)
defaults:
  - standard
  - _self_
