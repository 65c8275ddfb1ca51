"""Hydra callbacks (``hydra.callbacks`` in conf/hydra/default.yaml): checks that must happen before Hydra itself
creates the run's folder, where an error would otherwise be Hydra's traceback."""
from __future__ import annotations

import logging
import sys
from pathlib import Path
from typing import Any

from hydra.core.hydra_config import HydraConfig
from hydra.experimental.callback import Callback
from omegaconf import DictConfig, OmegaConf

from mvsmamba.runs.results import load_runs

log = logging.getLogger(__name__)


def _make(folder: Any) -> None:
    from mvsmamba.training.errors import describe_os_error  # torch and Lightning: only when a folder fails

    try:
        Path(str(folder)).mkdir(parents=True, exist_ok=True)
    except OSError as error:
        raise SystemExit(f"error: {describe_os_error(error)}") from None


def _hydra_key(config: DictConfig, key: str) -> Any:
    """``config.hydra.<key>`` resolved before Hydra starts the job: the default folders go through
    ``${hydra:runtime.cwd}``, whose resolver reads the HydraConfig singleton Hydra sets only later."""
    HydraConfig.instance().set_config(config)
    return OmegaConf.select(config, f"hydra.{key}")


class OutputFolderCheck(Callback):
    """The run's (or the sweep's) output folder can be made: else one line naming it and what to do."""

    def on_run_start(self, config: DictConfig, **kwargs: Any) -> None:
        _make(_hydra_key(config, "run.dir"))

    def on_multirun_start(self, config: DictConfig, **kwargs: Any) -> None:
        _make(_hydra_key(config, "sweep.dir"))


class SweepOnly(Callback):
    """A config that defines a sweep (``hydra.sweeper.params``: ``experiment=ablation/<table>``,
    ``hparams_search=...``) run without ``-m`` would silently train one default job: refuse, saying how to run it."""

    def on_run_start(self, config: DictConfig, **kwargs: Any) -> None:
        params = (config.hydra.get("sweeper") or {}).get("params") or {}
        if not params:
            return
        choices = config.hydra.runtime.get("choices") or {}
        named = next((f"{group}={choices[group]}" for group in ("experiment", "hparams_search") if choices.get(group)),
                     "this config")
        rows = "; ".join(f"{key}: {value}" for key, value in params.items())
        raise SystemExit(f"error: {named} is a sweep ({rows}): run it with -m, e.g. python src/"
                         f"{config.hydra.job.name}.py -m {named}")


class SweepSummary(Callback):
    """At the end of a multirun, one line per failed job (each job's failure is recorded in its results.json and
    the sweep goes on to its other jobs), and exit status 1 when any failed."""

    def on_multirun_end(self, config: DictConfig, **kwargs: Any) -> None:
        sweep_dir = Path(str(config.hydra.sweep.dir))
        if not sweep_dir.is_dir():
            return
        try:  # a job without results.json failed
            runs = load_runs([sweep_dir])
        except FileNotFoundError:  # no job wrote anything
            return
        failed = [r for r in runs if r.get("failed")]
        if not failed:
            log.info("sweep %s: all %d jobs finished", sweep_dir, len(runs))
            return
        lines = [f"sweep {sweep_dir}: {len(failed)} of {len(runs)} jobs failed"]
        for run in failed:
            what = " ".join(run.get("overrides", [])) or "(no overrides)"
            lines.append(f"  job {Path(run['folder']).name} [{what}]: {run.get('error')}")
        print("\n".join(lines), file=sys.stderr, flush=True)
        raise SystemExit(1)
