# @package _global_
# Number of training and testing views (appendix table, Tanks-and-Temples after BlendedMVS fine-tuning).
# `python src/train.py -m experiment=ablation/views [data=... data.root=...]`; then `python -m mvsmamba.tools.report <sweep dir>`.
# The basic sweeper takes the product: train 7/9/11 x test 21/11 (the paper's four rows among them).
task_name: ablation_views
hydra:
  sweeper:
    params:
      data.n_views: 7,9,11
      eval.n_views: 21,11
