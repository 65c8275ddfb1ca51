# MVSMamba's DTU dynamic fusion for data=dtu_test
defaults:
  - dynamic_dtu
  - _self_
