# MVSMamba's DTU dynamic fusion for data=synthetic
defaults:
  - dynamic_dtu
  - _self_
