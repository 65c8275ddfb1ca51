# data=tanks: MVSMamba's per-scene dynamic fusion, the scene taken from each scan's folder name
defaults:
  - dynamic_tanks
  - _self_
scene: auto
