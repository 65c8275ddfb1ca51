# Evaluation of a checkpoint on the data set's test scans: `python src/eval.py ckpt_path=... [data=...]`.
defaults:
  - _self_
  - model: mvsmamba
  - aggregation: dm_sdm
  - loss: ce
  # without data=, the data the checkpoint was trained on (its group and options); this one where it records none
  - data: synthetic
  # each data set's fusion (conf/fusion/<data>.yaml): dynamic on DTU-like and Tanks data, standard elsewhere
  - fusion: ${data}
  - trainer: cpu
  - logger: null
  - callbacks: eval
  - paths: default
  - hydra: default
  - experiment: null
  # debug=tiny|fdr|overfit|limit|profiler: quick runs that check the pipeline (conf/debug/)
  - debug: null

task_name: eval
# the job's name (its log file eval.log, its messages) whichever file starts it: src/eval.py or mvsmamba-eval
hydra:
  job:
    name: eval
# as in the lightning-hydra-template: silence the warnings that are not the run's business, warn about a sweep
# without tags, print the resolved config as a tree at the start (kept as config_tree.log in the run's folder)
extras:
  ignore_warnings: true
  enforce_tags: true
  print_config: true
# labels for the loggers (wandb tags) and the run's records, e.g. tags=[lr_search]
tags: []
seed: 0
# torch's CPU threads: a number, or auto = OMP_NUM_THREADS where set, else the physical cores shared equally among
# the jobs a parallel launcher runs at once (rows of one table compute alike). In run_info.json and results.json
cpu_threads: auto
# keep the memory of freed tensors in the process (glibc malloc on Linux; elsewhere nothing changes) instead of
# mapping every tensor above 32 MB afresh: faster CPU inference for a higher peak RSS (docs/benchmarks.md); false
# gives glibc's default back
retain_freed_memory: true
# views at validation/test time (null: data.n_views), e.g. 5 on DTU, 21 on Tanks-and-Temples
eval:
  n_views: null
  # write depth_est/, confidence/ (PFM + PNG), cams/, images/ per scan under <output_dir>/predictions
  outputs: true
  png: true
  # a rerun into the same eval.output_dir skips the views already written unless overwrite=true
  output_dir: null
  overwrite: false
  # fuse each scan into <output_dir>/points/<scan>.ply (+ .json: the fusion method and thresholds)
  fuse: true
  # the official DTU "SampleSet/MVS Data" folder: accuracy / completeness / overall (mm) of the fused clouds
  dtu_gt_dir: null
  # Tanks-and-Temples training ground truth (<scene>.ply, .json crop, _trans.txt): precision / recall / F-score
  tanks_gt_dir: null
  # fine-tune the network on the test scenes' own images before predicting (photometric self-supervision, no depth
  # labels; mvsmamba.training.adaptation): Adam steps (0 = off) at lr, on the soft depths of these stages;
  # results.json records it under adaptation. Off: on held-out scenes it helped two of three (docs/pretrained.md)
  adapt:
    steps: 0
    lr: 1.0e-4
    stages: [stage1, stage2, stage3, stage4]
# a checkpoint of this project (native), or the authors' release (official; see mvsmamba.checkpoints)
ckpt_format: native
# the checkpoint file; `pretrained`: the network pretrained on synthetic transfer scenes that the package ships
ckpt_path: ???
