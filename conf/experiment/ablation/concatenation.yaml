# @package _global_
# Feature concatenation (Tab. 6): source/reference-centred, static/dynamic.
# `python src/train.py -m experiment=ablation/concatenation [data=dtu data.root=...]`; then `python -m mvsmamba.tools.report <sweep dir>`.
task_name: ablation_concatenation
tags: [ablation, concatenation]
hydra:
  sweeper:
    params:
      aggregation: concat_source_static,concat_reference_static,concat_source_dynamic,dm_sdm
