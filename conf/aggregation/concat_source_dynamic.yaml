# concatenation ablation: source-centred dynamic scan
defaults:
  - dm_sdm
reference_first: false
