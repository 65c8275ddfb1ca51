# Evaluation of a checkpoint on the data set's test scans: `python src/eval.py ckpt_path=... [data=...]`.
defaults:
  - _self_
  - model: mvsmamba
  - aggregation: dm_sdm
  - loss: ce
  - data: synthetic
  - trainer: cpu
  - logger: null
  - callbacks: eval
  - paths: default
  - hydra: default
  - experiment: null

task_name: eval
seed: 0
# views at validation/test time (null: data.n_views), e.g. 5 on DTU, 21 on Tanks-and-Temples
eval:
  n_views: null
ckpt_path: ???
