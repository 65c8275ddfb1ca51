# concatenation ablation: reference-centred static scan
defaults:
  - dm_sdm
dynamic: false
