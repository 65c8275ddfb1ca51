# MVSMamba's DTU dynamic fusion for data=dtu_test_highres
defaults:
  - dynamic_dtu
  - _self_
