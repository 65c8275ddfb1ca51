"""The record of a run: its experiment and fingerprint, where it writes, which sweep job it is, and what it ran on
(``run_info.json`` in the output folder; the ``run`` part of every checkpoint's record)."""
from __future__ import annotations

import os
import platform
import subprocess
import time
from pathlib import Path
from typing import Any

from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig

from mvsmamba.runs.identity import experiment_config, fingerprint


def _git(*args: str) -> str | None:
    try:
        out = subprocess.run(["git", *args], cwd=Path(__file__).resolve().parent, capture_output=True, text=True,
                             timeout=10)
    except (OSError, subprocess.SubprocessError):
        return None
    return out.stdout.strip() if out.returncode == 0 else None


def _cpu_model() -> str:
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as info:
            line = next((line for line in info if line.startswith("model name")), "")
        return line.split(":", 1)[1].strip() if line else platform.processor()
    except OSError:
        return platform.processor()


def environment() -> dict[str, Any]:
    """What produced a run: git commit (and whether the tree was dirty), versions, device, CPU threads, and the
    selective-scan backend that ``scan_backend=auto`` takes on each device here (``auto_backend_choices``)."""
    import lightning  # here: start-up time: mvsmamba.runs (runs.identity with it) stays free of torch
    import torch  # here: start-up time, as lightning

    from mvsmamba.ssm.scan_backends import auto_backend_choices  # here: start-up time (it loads torch)

    status = _git("status", "--porcelain")
    return {"git_commit": _git("rev-parse", "HEAD"), "git_dirty": bool(status) if status is not None else None,
            "python": platform.python_version(), "platform": platform.platform(), "torch": str(torch.__version__),
            "lightning": lightning.__version__, "cuda": torch.version.cuda if torch.cuda.is_available() else None,
            "devices": torch.cuda.get_device_name(0) if torch.cuda.is_available() else _cpu_model(),
            "cpu_threads": torch.get_num_threads(), "cpu_count": os.cpu_count(),
            "scan_backend": auto_backend_choices()}


def launch_mode() -> str:
    """"MULTIRUN" inside a sweep (``-m``), else "RUN" (also outside Hydra)."""
    if not HydraConfig.initialized():
        return "RUN"
    mode = HydraConfig.get().get("mode")
    return "RUN" if mode is None else str(mode.name)


def job_identity() -> dict[str, Any]:
    """Which job of which launch this is: mode (RUN or MULTIRUN), sweep folder and job number, override string."""
    if not HydraConfig.initialized():
        return {"mode": None}
    hydra = HydraConfig.get()
    mode = launch_mode()
    job = {"mode": mode, "name": hydra.job.get("name"), "override_dirname": hydra.job.get("override_dirname")}
    if mode == "MULTIRUN":
        job.update(sweep_dir=str(Path(hydra.sweep.dir).resolve()), num=hydra.job.get("num"))
    return job


def run_record(cfg: DictConfig) -> dict[str, Any]:
    """The run's experiment config and fingerprint, output folder, job, overrides, choices and environment."""
    experiment = experiment_config(cfg)
    hydra = HydraConfig.get() if HydraConfig.initialized() else None
    return {"fingerprint": fingerprint(experiment), "task_name": cfg.get("task_name"),
            "output_dir": str(Path(cfg.paths.output_dir).resolve()), "job": job_identity(),
            "overrides": list(hydra.overrides.task) if hydra is not None else [],
            "choices": {k: v for k, v in (hydra.runtime.choices.items() if hydra is not None else {})
                        if not k.startswith("hydra")},
            "created": time.strftime("%Y-%m-%dT%H:%M:%S%z"), **environment(), "experiment": experiment}
