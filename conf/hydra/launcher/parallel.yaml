# Local parallel sweeps with joblib: `python src/train.py -m experiment=ablation/... hydra/launcher=parallel`.
# cpu_threads=auto gives each of the n_jobs jobs an equal share of the physical cores.
defaults:
  - joblib
n_jobs: 2
