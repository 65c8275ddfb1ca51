# @package _global_
# Loss function (appendix): L1 on regressed depth vs cross-entropy.
# `python src/train.py -m experiment=ablation/loss [data=dtu data.root=...]`; then `python -m mvsmamba.tools.report <sweep dir>`.
task_name: ablation_loss
tags: [ablation, loss]
hydra:
  sweeper:
    params:
      loss: l1,ce
