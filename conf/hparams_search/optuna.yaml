# @package _global_
# A hyper-parameter search with the Optuna sweeper: `python src/train.py -m hparams_search=optuna [data=...]`.
# Each trial trains with the sampled values; train.py returns `optimized_metric` to the sweeper, which proposes the
# next trial (TPE). The study's best values are written to <sweep dir>/optimization_results.yaml.
defaults:
  - override /hydra/sweeper: optuna

optimized_metric: val/mae
tags: [hparams_search]

hydra:
  sweeper:
    _target_: hydra_plugins.hydra_optuna_sweeper.optuna_sweeper.OptunaSweeper
    # in memory; a database URL (sqlite:///optuna.db) keeps the study across launches
    storage: null
    study_name: ${task_name}_optuna
    n_jobs: 1
    direction: minimize
    n_trials: 20
    sampler:
      _target_: optuna.samplers.TPESampler
      seed: ${seed}
      n_startup_trials: 10
    params:
      model.optimizer.lr: tag(log, interval(0.0001, 0.01))
      model.optimizer.weight_decay: choice(0.0, 0.0001)
      model.scheduler.warmup_iters: choice(100, 500)
