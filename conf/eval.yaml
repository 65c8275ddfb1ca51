# Evaluation of a checkpoint on the data set's test scans: `python src/eval.py ckpt_path=... [data=...]`.
defaults:
  - _self_
  - model: mvsmamba
  - aggregation: dm_sdm
  - loss: ce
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
seed: 0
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
# a checkpoint of this project (native), or the authors' release (official; see mvsmamba.checkpoints)
ckpt_format: native
ckpt_path: ???
