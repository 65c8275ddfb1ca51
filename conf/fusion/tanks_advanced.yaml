# data=tanks_advanced: MVSMamba's per-scene dynamic fusion (16 fusion views on the advanced set)
defaults:
  - tanks
  - _self_
