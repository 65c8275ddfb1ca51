# @package _global_
# Aggregation modules and scan strategies (Tab. 4): none, DCN, FMT, ET, VMamba, EVMamba, JamMa, MVSMamba.
# `python src/train.py -m experiment=ablation/aggregation [data=dtu data.root=...]`; then `python -m mvsmamba.tools.report <sweep dir>`.
task_name: ablation_aggregation
tags: [ablation, aggregation]
hydra:
  sweeper:
    params:
      aggregation: none,dcn,fmt,et,vmamba,evmamba,jamma,dm_sdm
