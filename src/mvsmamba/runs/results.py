"""``results.json``, what every run reports in its output folder, written and read here.

A finished run writes its task, the overrides and config choices that define it, its seed, size and metrics
(:func:`write_results`); a sweep job that failed writes ``failed`` and ``error`` instead (:func:`record_failure`).
:func:`load_runs` reads every job of sweep folders back (``mvsmamba.tools.report``, the summary at a sweep's end), a
job folder without the file counting as failed, and :func:`experiment_identities` says which runs are the same
experiment but for the seed (one row of a report, pooled over seeds).
"""
from __future__ import annotations

import json
from pathlib import Path
from typing import Any, Iterable, Sequence

from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig, OmegaConf

from mvsmamba.runs.identity import fingerprint, in_experiment
from mvsmamba.utils.atomic import atomic_path

RESULTS_FILE = "results.json"
RUN_INFO_FILE = "run_info.json"
#: what the runs of one report row may differ in, besides what is not the experiment (identity.NOT_THE_EXPERIMENT)
POOLED = ("seed",)


# ------------------------------------------------------------------------------------------------ writing

def hydra_choices() -> dict[str, str]:
    """The config groups' options this run composed ({} outside Hydra), Hydra's own left out."""
    if not HydraConfig.initialized():
        return {}
    return {k: v for k, v in HydraConfig.get().runtime.choices.items() if not k.startswith("hydra")}


def _identity(cfg: DictConfig) -> dict[str, Any]:
    overrides = list(HydraConfig.get().overrides.task) if HydraConfig.initialized() else []
    return {"task": cfg.get("task_name"), "overrides": overrides, "choices": hydra_choices(), "seed": cfg.get("seed")}


def write_json(path: Path, record: dict) -> None:
    """Atomically (a reader never sees half a file), and a full disk's error names ``path``."""
    with atomic_path(path) as tmp:
        tmp.write_text(json.dumps(record, indent=2, default=str))


def write_results(cfg: DictConfig, metrics: dict, n_params: int, efficiency: dict | None = None,
                  **extra: Any) -> Path:
    """``results.json`` in the run's output folder (``cfg.paths.output_dir``): the overrides that define the run,
    its size (``params``), its ``metrics`` ({split: {name: value}}), ``efficiency`` and ``extra``."""
    record = {**_identity(cfg), "params": n_params, "metrics": metrics, "efficiency": efficiency or {}, **extra}
    path = Path(cfg.paths.output_dir) / RESULTS_FILE
    write_json(path, record)
    return path


def record_failure(cfg: DictConfig, error: str) -> Path:
    """A failed sweep job's ``results.json`` (``failed``, ``error``), so the report shows its row as failed."""
    path = Path(cfg.paths.output_dir) / RESULTS_FILE
    write_json(path, {**_identity(cfg), "failed": True, "error": error})
    return path


# ------------------------------------------------------------------------------------------------ reading

def _job_overrides(job: Path) -> list[str]:
    path = job / ".hydra" / "overrides.yaml"
    if not path.exists():
        return []
    return [str(o) for o in OmegaConf.load(path)]


def _run_info(folder: Path) -> dict:
    try:
        return json.loads((folder / RUN_INFO_FILE).read_text())
    except (OSError, ValueError):
        return {}


def _job_order(job: Path) -> list:
    """Sweep jobs in their numbers' order (2 before 10)."""
    return [(0, int(part), "") if part.isdigit() else (1, 0, part) for part in job.parts]


def load_runs(folders: Iterable[Path]) -> list[dict]:
    """Every run under ``folders`` (sweep folders with numbered jobs, or single run folders): its results.json
    with ``folder`` and ``info`` (run_info.json) added; a job folder without results.json is a failed run."""
    runs = []
    for folder in map(Path, folders):
        if not folder.is_dir():
            raise FileNotFoundError(f"{folder} is not a folder (give a multirun folder of src/train.py)")
        jobs = sorted({p.parent for p in folder.rglob(RESULTS_FILE)} |
                      {p.parent.parent for p in folder.rglob(".hydra/overrides.yaml")}, key=_job_order)
        for job in jobs:
            try:
                record = json.loads((job / RESULTS_FILE).read_text())
            except (OSError, ValueError):
                record = {"failed": True, "error": "no results.json (the job died or is still running)",
                          "overrides": _job_overrides(job), "choices": {}}
            runs.append({**record, "folder": str(job), "info": _run_info(job)})
    if not runs:
        raise FileNotFoundError(f"no results.json under {', '.join(map(str, folders))} "
                                "(is it a multirun folder of src/train.py?)")
    return runs


def run_overrides(run: dict) -> dict[str, str]:
    """{key: value} of a loaded run's command-line overrides (``+``/``~`` prefixes dropped)."""
    return dict(o.lstrip("+~").split("=", 1) for o in run.get("overrides", []) if "=" in o)


def experiment_settings(run: dict) -> dict[str, str]:
    """The run's overrides that are part of its experiment, but for the seed: an experiment's identity when the run
    has no run_info.json (an older results.json, a job that died before writing it)."""
    return {key: value for key, value in run_overrides(run).items() if in_experiment(key) and key not in POOLED}


def recorded_experiment(run: dict) -> dict | None:
    """The experiment config its run_info.json records, or None."""
    return (run.get("info") or {}).get("experiment")


def experiment_identities(runs: Sequence[dict]) -> list[str]:
    """Per run, what its row pools over: the fingerprint of its experiment config (run_info.json) without the seed;
    for a run without one, that of a run with the same experiment overrides, else the fingerprint of its
    overrides (minus the seed and what is not the experiment)."""
    recorded = [fingerprint(recorded_experiment(r), without=POOLED) if recorded_experiment(r) is not None else None
                for r in runs]
    overridden = [fingerprint(experiment_settings(run)) for run in runs]
    known: dict[str, str] = {}
    for mine, settings in zip(recorded, overridden):
        if mine is not None:
            known.setdefault(settings, mine)
    return [mine or known.get(settings, f"overrides {settings}") for mine, settings in zip(recorded, overridden)]
