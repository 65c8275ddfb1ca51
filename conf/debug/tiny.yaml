# @package _global_
# The whole pipeline in seconds on a laptop CPU: data=tiny (generated at 64x64, one scan per split, 12 views, one
# light, 3 views per sample), one epoch of 2 steps. A smoke test before a long run, and the tests' shared
# configuration: `python src/train.py debug=tiny`, `python src/eval.py debug=tiny ckpt_path=...`.
defaults:
  - override /data: tiny
trainer:
  max_epochs: 1
  enable_progress_bar: false
callbacks:
  rich_progress_bar: null
  # the learned confidence head in about a second: a few validation samples, a short fit
  confidence_head:
    views: [2, 3]
    samples: 2
    pixels_per_view: 1024
    steps: 50
