# MVSMamba's DTU dynamic fusion for data=dtu
defaults:
  - dynamic_dtu
  - _self_
