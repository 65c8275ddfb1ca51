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
  # debug=tiny|fdr|overfit|limit|profiler: quick runs that check the pipeline (conf/debug/)
  - debug: null

task_name: train
# seeds initialisation, data order, view sampling and augmentation
seed: 0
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
# start from this checkpoint's weights with a fresh optimizer and schedule (fine-tuning, e.g. DTU -> BlendedMVS)
init_from: null
# after fitting, evaluate the final weights on the data set's test scans and print the depth metrics
test: true
