# concatenation ablation: source-centred static scan
defaults:
  - dm_sdm
reference_first: false
dynamic: false
