# @package _global_
# Weight sharing of the four DM Mamba blocks (Tab. 7).
# `python src/train.py -m experiment=ablation/sharing [data=dtu data.root=...]`; then `python -m mvsmamba.tools.report <sweep dir>`.
task_name: ablation_sharing
tags: [ablation, sharing]
hydra:
  sweeper:
    params:
      aggregation: dm_sdm_shared,dm_sdm
