# Local parallel sweeps with joblib: `python src/train.py -m experiment=ablation/... hydra/launcher=parallel`.
# Each job takes torch's threads; on a small CPU keep n_jobs x threads within the cores.
defaults:
  - joblib
n_jobs: 2
