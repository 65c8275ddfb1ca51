# @package _global_
# The paper's component ablation (Tab. 3 / appendix depth table): full, w/o DM, w/o SDM, w/o MLP.
# `python src/train.py -m experiment=ablation/components [data=dtu data.root=...]`; then `python -m mvsmamba.tools.report <sweep dir>`.
task_name: ablation_components
tags: [ablation, components]
hydra:
  sweeper:
    params:
      aggregation: dm_sdm,sdm,dm,dm_sdm_nomlp
