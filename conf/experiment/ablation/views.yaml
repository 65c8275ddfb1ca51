# @package _global_
# Number of training and testing views (appendix Tab. 16: Tanks-and-Temples F-score after BlendedMVS fine-tuning).
# Each training-view count is trained once and tested at 21 and at 11 views (test_views), giving the paper's rows
# 7/21, 9/21, 11/21 and 11/11 (and the others of the product). Testing at 21 views needs 20 sources per reference
# in pair.txt (the synthetic data lists 20; the Tanks-and-Temples pairs of MVSFormer do).
# `python src/train.py -m experiment=ablation/views [data=... data.root=...]`; then
# `python -m mvsmamba.tools.report <sweep dir>`.
task_name: ablation_views
tags: [ablation, views]
test_views: [21, 11]
hydra:
  sweeper:
    params:
      data.n_views: 7,9,11
