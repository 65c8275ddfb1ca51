# The full MVSMamba: DM module at scale 0 (encoder, 1/8), SDM module at scale 1 (decoder, 1/4). 1.31 M parameters.
_target_: mvsmamba.models.aggregation.MambaAggregation
_partial_: true
dm_scales: [0]
sdm_scales: [1]
mlp: true
shared: false
reference_first: true
dynamic: true
# sub-grid of each direction per source: "released" (the authors' code and weights) or "equation" (the paper's
# starting-coordinate equation read literally; a different Latin square)
subgrid_table: released
# "paper": true (token, channel) sequences in the SDM; "authors": the released code's reinterpreted layout
sdm_token_layout: paper
# auto | chunked | reference | cpu (the C++ kernel) | triton | cuda (mamba-ssm's kernel, when installed, on a GPU)
scan_backend: auto
