# Training: `python src/train.py [group=option ...] [key=value ...]`. The defaults are the CPU quickstart:
# the full MVSMamba network (aggregation=dm_sdm) on the embedded synthetic DTU-layout data set.
defaults:
  - _self_
  - model: mvsmamba
  - aggregation: dm_sdm
  - loss: ce
  - data: synthetic
  - trainer: cpu
  - logger: csv
  - callbacks: default
  - paths: default
  - hydra: default
  - experiment: null
  # hparams_search=optuna: a hyper-parameter search with the Optuna sweeper (conf/hparams_search/)
  - hparams_search: null
  # debug=tiny|fdr|overfit|limit|profiler: quick runs that check the pipeline (conf/debug/)
  - debug: null

task_name: train
# the job's name (its log file train.log, its messages) whichever file starts it: src/train.py or mvsmamba-train
hydra:
  job:
    name: train
# seeds initialisation, data order, view sampling and augmentation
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
# mapping every tensor above 32 MB afresh: faster, for a higher peak RSS (docs/benchmarks.md). Off for training,
# where the peak decides what fits; eval.py has it on
retain_freed_memory: false
# views at validation/test time (null: data.n_views), e.g. 5 on DTU, 21 on Tanks-and-Temples
eval:
  n_views: null
# resume this checkpoint (its network, optimizer, schedule and data position); "last": the newest last.ckpt of a run
# of this same experiment
ckpt_path: null
# start from this checkpoint's weights with a fresh optimizer and schedule (fine-tuning, e.g. DTU -> BlendedMVS);
# `pretrained`: the package's network pretrained on synthetic transfer scenes
init_from: null
# the metric a hyper-parameter search optimises (e.g. val/mae): train.py returns it to the sweeper
optimized_metric: null
# after fitting, evaluate the final weights on the data set's test scans and print the depth metrics
test: true
# test the final weights once per view count listed (results test@21, test@11, ...) instead of once with
# eval.n_views: the views table trains each training-view count once and tests it at every count here
test_views: null
