# DTU test set as the authors test MVSMamba* (trained at high resolution): the bound 1200x1600 keeps 1152x1600.
defaults:
  - dtu_test
options:
  max_size: [1200, 1600]
