# `fusion=dynamic` (DESIGN.md's spelling): MVSMamba's DTU dynamic fusion; Tanks-and-Temples: fusion=dynamic_tanks.
defaults:
  - dynamic_dtu
  - _self_
