"""The console entry points ``mvsmamba-train`` and ``mvsmamba-eval``, and what ``python src/train.py`` and
``python src/eval.py`` run: Hydra's main over the repository's ``conf/`` folder, with the fast ``--help`` of
:mod:`mvsmamba.training.help` (which imports neither torch nor Lightning).

The configs are the repository's, found beside the package (``<repo>/conf``): an editable install
(``pip install -e .``) has them, a wheel does not, and the entry point says so in one line.
"""
from __future__ import annotations

import sys
from pathlib import Path
from typing import Callable

import hydra
from omegaconf import DictConfig

# the config resolvers (the run's folder among them); light, unlike the tasks, which `--help` never imports
from mvsmamba.training.help import print_help_if_asked
from mvsmamba.utils import resolvers

#: the repository's config folder: src/mvsmamba/training/entry_points.py -> <repo>/conf
CONF_DIR = Path(__file__).resolve().parents[3] / "conf"


def train_task(cfg: DictConfig) -> float | None:
    """The value of ``optimized_metric`` (for hparams_search=...), else None."""
    # a sweep job in another process (joblib, submitit) gets this function by reference or by value: naming the
    # resolvers here makes that process import them before Hydra resolves the job's folder
    resolvers.register()
    from mvsmamba.training.errors import run  # torch and Lightning (seconds of imports): not for --help
    from mvsmamba.training.fit import optimized_value, train

    return run(lambda c: optimized_value(train(c), c.get("optimized_metric")), cfg)


def eval_task(cfg: DictConfig) -> None:
    resolvers.register()  # as in train_task
    from mvsmamba.training.errors import run  # torch and Lightning (seconds of imports): not for --help
    from mvsmamba.training.evaluate import evaluate

    run(evaluate, cfg)


def _main(script: str, task: Callable[[DictConfig], object]) -> None:
    """Hydra's main of ``conf/<script>.yaml`` running ``task`` on ``sys.argv``, or the fast help page."""
    if not (CONF_DIR / f"{script}.yaml").is_file():
        raise SystemExit(f"error: no {script}.yaml in {CONF_DIR}: the entry points read the repository's conf/ "
                         "folder; install the repository editable (pip install -e .) or run python src/"
                         f"{script}.py from a checkout")
    if print_help_if_asked(script, sys.argv[1:], CONF_DIR):
        return
    hydra.main(version_base="1.3", config_path=str(CONF_DIR), config_name=script)(task)()


def train_main() -> None:
    """``mvsmamba-train [group=option ...] [key=value ...]``: the same as ``python src/train.py ...``."""
    _main("train", train_task)


def eval_main() -> None:
    """``mvsmamba-eval ckpt_path=... [data=...]``: the same as ``python src/eval.py ...``."""
    _main("eval", eval_task)
