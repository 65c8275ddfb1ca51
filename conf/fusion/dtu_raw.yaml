# MVSMamba's DTU dynamic fusion for data=dtu_raw
defaults:
  - dynamic_dtu
  - _self_
