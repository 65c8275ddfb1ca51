"""How many CPU threads torch uses in a run (``cpu_threads`` in conf/train.yaml and conf/eval.yaml).

Results on the CPU depend on the thread count (reductions split differently), so the rows of one table must run with
the same count: ``auto`` gives every job the same share of the machine, whichever launcher runs it, and the count
is recorded in ``run_info.json`` and ``results.json``.
"""
from __future__ import annotations

import logging
import os
from typing import Any

log = logging.getLogger(__name__)

__all__ = ["configure_threads", "cpu_processes", "parallel_jobs", "threads_for"]


def parallel_jobs(launcher: Any) -> int:
    """How many jobs a Hydra launcher config runs at once on this machine (joblib's ``n_jobs``; 1 otherwise)."""
    if launcher is None or "joblib" not in str(launcher.get("_target_", "")).lower():
        return 1
    n_jobs = int(launcher.get("n_jobs") or 1)
    cores = os.cpu_count() or 1
    return cores if n_jobs < 0 else max(1, min(n_jobs, cores))


def cpu_processes(trainer: Any) -> int:
    """How many training processes a Trainer config starts on this machine's CPU (``trainer=ddp_cpu``: devices)."""
    devices = trainer.get("devices")
    if trainer.get("accelerator") != "cpu" or not isinstance(devices, int) or devices < 1:
        return 1
    return devices


def threads_for(setting: Any, jobs: int, default: int) -> int:
    """The thread count ``setting`` (``auto`` or a positive int) means for one of ``jobs`` parallel jobs, with
    torch's ``default`` for the whole machine: ``auto`` is ``default // jobs`` (at least 1)."""
    if setting in (None, "auto"):
        return max(1, default // max(jobs, 1))
    try:
        threads = int(setting)
    except (TypeError, ValueError):
        threads = 0
    if threads < 1 or str(setting).strip() != str(threads):
        raise ValueError(f"cpu_threads must be 'auto' or a positive integer, got {setting!r}")
    return threads


def configure_threads(cfg: Any, launcher: Any = None) -> int:
    """Set torch's intra-op threads from ``cfg.cpu_threads``, the launcher config of a ``-m`` launch (None for a
    single run) and the trainer; returns the count."""
    import torch  # here: utils stays free of torch (launcher-side helpers above and resolvers run without it)

    setting = cfg.get("cpu_threads", "auto")
    if setting in (None, "auto") and os.environ.get("OMP_NUM_THREADS"):
        return torch.get_num_threads()  # the user's own choice for this process
    jobs = parallel_jobs(launcher) * cpu_processes(cfg.get("trainer") or {})
    # from the machine, not from torch's current count: a joblib worker may start with fewer threads, which is
    # what made rows of one table disagree
    threads = threads_for(setting, jobs, _machine_threads())
    if threads != torch.get_num_threads():
        torch.set_num_threads(threads)
    log.debug("cpu threads: %d (%d parallel job(s))", threads, jobs)
    return threads


def _machine_threads() -> int:
    """Physical cores (torch's own default), else the logical CPUs."""
    cores = set()
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as info:
            physical = core = None
            for line in info:
                if line.startswith("physical id"):
                    physical = line.split(":", 1)[1].strip()
                elif line.startswith("core id"):
                    core = line.split(":", 1)[1].strip()
                    cores.add((physical, core))
    except OSError:
        pass
    affinity = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
    return max(1, min(len(cores) or affinity, affinity))
