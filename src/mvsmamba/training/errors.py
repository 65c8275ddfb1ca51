"""How an entry point's task ends: bad input as one line and exit status 1 (no traceback), a stop signal with 143
(130 for Ctrl-C) after the checkpoint is saved, and in a sweep a failed job recorded in its ``results.json`` while
the sweep goes on (:func:`run`)."""
from __future__ import annotations

import errno
import logging
from typing import Any, Callable

import hydra
from hydra.core.hydra_config import HydraConfig
from hydra.errors import InstantiationException
from lightning.pytorch.utilities.exceptions import SIGTERMException
from omegaconf import DictConfig, OmegaConf

from mvsmamba.checkpoints import CheckpointError
from mvsmamba.data import MVSDataError
from mvsmamba.runs import launch_mode
from mvsmamba.runs.results import record_failure
from mvsmamba.training import extras
from mvsmamba.training.callbacks import preemption
from mvsmamba.utils import host_memory
from mvsmamba.utils.threads import configure_threads

log = logging.getLogger(__name__)

#: errors caused by what the user gave (paths, files, sizes, values): reported as one line, without a traceback
INPUT_ERRORS = (MVSDataError, CheckpointError)

#: exit status of a run stopped by SIGTERM/SIGUSR1 (or Ctrl-C) after saving its checkpoint: 128 + the signal
PREEMPTED_EXIT_STATUS = 143
INTERRUPTED_EXIT_STATUS = 130

_WRITABLE = "choose a folder you can write (e.g. paths.log_dir=... or eval.output_dir=...)"
#: what to do about an OSError, by errno
_OS_ERROR_HINTS = {
    errno.EACCES: _WRITABLE,
    errno.EPERM: _WRITABLE,
    errno.EROFS: "the file system is read-only; choose another folder (e.g. paths.log_dir=...)",
    errno.ENOSPC: "free some space there, or write elsewhere (paths.log_dir=..., eval.output_dir=...)",
    errno.EDQUOT: "your disk quota is used up; free some space or write elsewhere (paths.log_dir=...)",
}


def describe_os_error(error: OSError) -> str:
    """'No space left on device: <path> (free some space there, ...)' for an OSError with a file name."""
    if error.filename is None:
        return str(error)
    hint = _OS_ERROR_HINTS.get(error.errno)
    return f"{error.strerror or error}: {error.filename}" + (f" ({hint})" if hint else "")


def missing_value_message(cfg: DictConfig, key: str) -> str:
    """One line saying what to put in the mandatory key ``key`` (``???`` in the config)."""
    entry = "eval.py" if cfg.get("task_name") == "eval" else "train.py"
    if key == "data.root":
        choice = HydraConfig.get().runtime.choices.get("data") if HydraConfig.initialized() else None
        layout = "its data set's folder"
        try:
            layout = getattr(hydra.utils.get_class(cfg.data.dataset["_target_"]), "LAYOUT", layout)
        except Exception:  # noqa: BLE001 - a hint only
            pass
        return (f"data.root is not set: it must be {layout}; e.g. python src/{entry} data={choice or '...'} "
                f"data.root=/path/to/it")
    if key == "ckpt_path":
        return ("ckpt_path is not set: the checkpoint to evaluate, e.g. "
                "ckpt_path=logs/train/runs/<run>/checkpoints/last.ckpt (it rebuilds its own network), or "
                "ckpt_path=null (an untrained network)")
    return f"{key} is not set (??? in the config): give it on the command line, e.g. python src/{entry} {key}=..."


def check_mandatory(cfg: DictConfig) -> None:
    """Every mandatory value (``???``) is set, else one line naming the first key and what to put there."""
    missing = sorted(k for k in OmegaConf.missing_keys(cfg) if not k.startswith("hydra"))
    if missing:
        raise MVSDataError(missing_value_message(cfg, missing[0]))


def _users_error(error: BaseException) -> BaseException | None:
    """The user's error behind ``error`` (Hydra wraps what a constructor raises in an InstantiationException), or
    None when it is a bug."""
    while isinstance(error, InstantiationException) and error.__cause__ is not None:
        error = error.__cause__
    return error if isinstance(error, (*INPUT_ERRORS, OSError)) else None


def _in_sweep() -> bool:
    return launch_mode() == "MULTIRUN"


def run(task: Callable[[DictConfig], Any], cfg: DictConfig) -> Any:
    """Run an entry point's task; bad input ends the process with a one-line message and exit status 1, a stop
    signal (checkpoint saved by :class:`~mvsmamba.training.callbacks.PreemptionCheckpoint`) with 143 (130 for
    Ctrl-C). In a sweep, a job that fails records why in its ``results.json`` and returns None, so the sweep goes
    on to its other jobs (:class:`~mvsmamba.training.hydra_callbacks.SweepSummary` lists the failures at the end)."""
    if not _in_sweep():
        return _run(task, cfg)
    try:
        return _run(task, cfg)
    except SystemExit as stop:
        if stop.code in (None, 0, PREEMPTED_EXIT_STATUS, INTERRUPTED_EXIT_STATUS):
            raise
        message = str(stop.code).removeprefix("error: ")
    except Exception as error:  # noqa: BLE001 - a bug in one job must not stop the sweep's other jobs
        log.exception("job failed")
        message = f"{type(error).__name__}: {error}"
    log.error("job failed: %s", message)
    try:
        record_failure(cfg, message)
    except OSError as problem:  # the summary at the sweep's end still lists the job (it has no results.json)
        log.error("could not record the failure: %s", describe_os_error(problem))
    return None


def _run(task: Callable[[DictConfig], Any], cfg: DictConfig) -> Any:
    try:
        check_mandatory(cfg)
        extras.apply(cfg)
        try:
            configure_threads(cfg, HydraConfig.get().launcher if _in_sweep() else None)
        except ValueError as error:
            raise MVSDataError(str(error)) from None
        host_memory.configure(cfg)
        return task(cfg)
    except (*INPUT_ERRORS, OSError, InstantiationException) as error:
        cause = _users_error(error)
        if cause is None:
            raise
        raise SystemExit(f"error: {describe_os_error(cause) if isinstance(cause, OSError) else cause}") from None
    except SIGTERMException:
        interrupted = preemption.stop_signal() == "SIGINT"
        log.warning("run stopped by %s; resume it with ckpt_path=last", "Ctrl-C" if interrupted else "a signal")
        raise SystemExit(INTERRUPTED_EXIT_STATUS if interrupted else PREEMPTED_EXIT_STATUS) from None
