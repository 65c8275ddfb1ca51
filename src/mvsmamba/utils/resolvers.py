"""OmegaConf resolvers the configs use; importing this module registers them."""
from __future__ import annotations

import itertools
import os
import secrets
from pathlib import Path
from typing import Iterable, Iterator, Mapping

from omegaconf import OmegaConf

PACKAGE_DIR = Path(__file__).resolve().parents[1]


def package_path(relative: str) -> str:
    """Absolute path of a file shipped inside the package (e.g. the standard scan lists)."""
    path = PACKAGE_DIR / relative
    if not path.exists():
        raise FileNotFoundError(f"{relative} is not shipped with mvsmamba ({path})")
    return str(path)


def scene_names(setting: str, count: int, start: int = 0) -> list[str]:
    """Names of generated scenes: ``${scene_names:train,400}`` -> train_0000 ... train_0399 (``start`` first)."""
    return [f"{setting}_{i:04d}" for i in range(int(start), int(start) + int(count))]


#: what names the scheduler's job, tried in order and joined by "_": a SLURM array task, then any SLURM job
JOB_ID_VARIABLES: tuple[tuple[str, ...], ...] = (("SLURM_ARRAY_JOB_ID", "SLURM_ARRAY_TASK_ID"), ("SLURM_JOB_ID",))
#: how many names a run tries before giving up on a folder of its own (each taken name is another process's run)
CLAIM_TRIES = 1000

#: stem -> the folder this process claimed for it (Hydra resolves the run's folder more than once)
_claimed: dict[str, str] = {}


def job_id(environ: Mapping[str, str] | None = None) -> str | None:
    """``<array job>_<task>`` of a SLURM array task, the job id of another SLURM job, None outside SLURM."""
    environ = os.environ if environ is None else environ
    for names in JOB_ID_VARIABLES:
        values = [environ.get(name, "") for name in names]
        if all(values):
            return "_".join(values)
    return None


def _one_task_of_several(environ: Mapping[str, str]) -> bool:
    """A task of a SLURM job step with several (``srun --ntasks`` > 1: the ranks of one multi-node run)."""
    tasks = environ.get("SLURM_NTASKS", "1")
    return job_id(environ) is not None and tasks.isdigit() and int(tasks) > 1


def _names(stem: str, environ: Mapping[str, str]) -> Iterator[str]:
    """``<stem>_<job id>``, then ``-2``, ``-3``... with a SLURM job; else ``<stem>_<4 random hex digits>``, drawn
    again each time."""
    job = job_id(environ)
    for attempt in range(1, CLAIM_TRIES + 1):
        if job is None:
            yield f"{stem}_{secrets.token_hex(2)}"
        else:
            yield f"{stem}_{job}" + (f"-{attempt}" if attempt > 1 else "")


def _claim(names: Iterable[str]) -> str | None:
    """The first of ``names`` made here by an exclusive mkdir (a name that exists is another run's); None where no
    folder can be made at all (no permission, a full disk)."""
    for name in names:
        try:
            Path(name).parent.mkdir(parents=True, exist_ok=True)
            Path(name).mkdir()
            return name
        except FileExistsError:
            continue
        except OSError:
            return None
    raise FileExistsError(f"{CLAIM_TRIES} names of this run's folder are taken, the last {name}")


def run_folder(stem: str, environ: Mapping[str, str] | None = None) -> str:
    """The folder of a run or a sweep (``hydra.run.dir``, ``hydra.sweep.dir``): ``<stem>_<id>``, made here with an
    exclusive mkdir, which one process alone can win, so two runs started in the same second never share one.

    id: the SLURM job (``<array job>_<task>`` in an array), else 4 random hex digits; a name another process took
    is passed over for the next (:func:`_names`). The tasks of one multi-task SLURM step (the ranks of one run)
    share ``<stem>_<job>``. The same stem gives the same folder for the rest of the process. Where no folder can
    be made (no permission, a full disk) the first name is returned, for Hydra's own mkdir and the output-folder
    check to report with the path."""
    if stem not in _claimed:
        environ = os.environ if environ is None else environ
        names = _names(stem, environ)
        first = next(names)
        shared = _one_task_of_several(environ)
        _claimed[stem] = first if shared else _claim(itertools.chain([first], names)) or first
    return _claimed[stem]


#: name -> (resolver, whether OmegaConf caches its value in the config)
RESOLVERS = {
    "scene_names": (scene_names, False),
    "pkg_path": (package_path, False),
    # cached: the jobs of a sweep in other processes (joblib, submitit) get the sweep's folder with the config
    "run_folder": (run_folder, True),
}


def register() -> None:
    """Register :data:`RESOLVERS` with OmegaConf (importing this module does; again is harmless)."""
    for name, (resolver, cached) in RESOLVERS.items():
        if not OmegaConf.has_resolver(name):
            OmegaConf.register_new_resolver(name, resolver, use_cache=cached)


register()
