# `fusion=dynamic`: MVSMamba's DTU dynamic fusion (the same as fusion=dynamic_dtu); Tanks-and-Temples: fusion=dynamic_tanks.
defaults:
  - dynamic_dtu
  - _self_
