# data=tiny: the synthetic data's fusion
defaults:
  - synthetic
  - _self_
