# @package _global_
# Placement of DM and SDM across FPN scales (Tab. 5).
# `python src/train.py -m experiment=ablation/scales [data=dtu data.root=...]`; then `python -m mvsmamba.tools.report <sweep dir>`.
task_name: ablation_scales
tags: [ablation, scales]
hydra:
  sweeper:
    params:
      aggregation: dm,dm_s01,dm_s012,dm_s0123,dm_sdm,dm_sdm_s12,dm_sdm_s123
