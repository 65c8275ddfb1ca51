"""``ckpt_path=last``: the ``last.ckpt`` of an earlier run of *this* experiment, never of another.

A candidate matches when the run record in the checkpoint has this run's fingerprint (the resolved config without
where and how it runs, :mod:`mvsmamba.runs.identity`). Among matches the run's own output folder comes first (a
requeued job), then the same job of the same sweep, then the newest. Where none matches, the error lists what was
found and how each differs.
"""
from __future__ import annotations

import logging
from pathlib import Path
from typing import Any, Mapping

import torch

from mvsmamba.checkpoints.files import CheckpointError
from mvsmamba.checkpoints.records import RECORD_KEY
from mvsmamba.runs.identity import describe_differences, differences, fingerprint

log = logging.getLogger(__name__)

#: how many non-matching candidates the error names
SHOWN = 4


def recorded_run(path: Path) -> dict[str, Any] | None:
    """The run record inside a checkpoint, or None (no record, or not a readable checkpoint)."""
    for weights_only in (True, False):
        try:
            checkpoint = torch.load(path, map_location="cpu", mmap=True, weights_only=weights_only)
        except Exception:  # noqa: BLE001 - an unreadable candidate is simply not a match
            continue
        record = checkpoint.get(RECORD_KEY) if isinstance(checkpoint, Mapping) else None
        run = record.get("run") if isinstance(record, Mapping) else None
        return dict(run) if isinstance(run, Mapping) else None
    return None


def _how_they_differ(run: Mapping[str, Any], theirs: Mapping[str, Any]) -> str:
    """Group choices first ('aggregation=dm_sdm (there none)'), then the keys outside the groups that differ."""
    ours_chosen, their_chosen = run.get("choices") or {}, theirs.get("choices") or {}
    groups = [g for g in sorted(ours_chosen.keys() | their_chosen.keys()) if ours_chosen.get(g) != their_chosen.get(g)]
    parts = [f"{g}={ours_chosen.get(g)} (there {their_chosen.get(g)})" for g in groups]
    diff = {k: v for k, v in differences(run.get("experiment") or {}, theirs.get("experiment") or {}).items()
            if not any(k == g or k.startswith(g + ".") for g in groups)}
    if diff:
        parts.append(describe_differences(diff, "there", shown=3))
    return ", ".join(parts) or "nothing recorded (an older run record)"


def _rank(path: Path, theirs: Mapping[str, Any], run: Mapping[str, Any]) -> tuple:
    own = str(path.resolve().parent.parent) == run.get("output_dir")
    job, their_job = run.get("job") or {}, theirs.get("job") or {}
    same_job = job.get("sweep_dir") is not None and (their_job.get("sweep_dir"), their_job.get("num")) == (
        job.get("sweep_dir"), job.get("num"))
    # newest: the last written; between files written in the same clock tick, the later folder name (run folders
    # are named <date>_<time>_<id>, so names sort by their start)
    return own, same_job, path.stat().st_mtime_ns, str(path)


def _fingerprint_of(theirs: Mapping[str, Any]) -> str | None:
    """A recorded run's fingerprint as this version computes it from its experiment (a key declared since, at its
    default, changes nothing), else the one it recorded."""
    experiment = theirs.get("experiment")
    return fingerprint(experiment) if isinstance(experiment, Mapping) else theirs.get("fingerprint")


def find_resume_checkpoint(log_dir: str | Path, task_name: str, run: Mapping[str, Any]) -> Path:
    """The ``last.ckpt`` under ``log_dir/task_name`` (or in the run's own output folder) written by a run with
    ``run["fingerprint"]``; raises FileNotFoundError when there is none at all, CheckpointError when none matches."""
    root = Path(log_dir) / str(task_name)
    own = Path(run["output_dir"]) / "checkpoints" / "last.ckpt"
    candidates = sorted(set(root.rglob("checkpoints/last.ckpt")) | ({own} if own.is_file() else set()))
    if not candidates:
        raise FileNotFoundError(f"ckpt_path=last: no earlier run of {task_name!r} has a last.ckpt under {root}")
    matches, others = [], []
    for path in candidates:
        theirs = recorded_run(path)
        if theirs is not None and _fingerprint_of(theirs) == run["fingerprint"]:
            matches.append((path, theirs))
        else:
            others.append((path, theirs))
    if not matches:
        described = []
        for path, theirs in others[:SHOWN]:
            why = ("records no run: written by another version or not a checkpoint" if theirs is None
                   else "differs in " + _how_they_differ(run, theirs))
            described.append(f"{path.parent.parent} ({why})")
        more = f", and {len(others) - SHOWN} more" if len(others) > SHOWN else ""
        raise CheckpointError(f"ckpt_path=last: none of the {len(others)} last.ckpt under {root} is of this "
                              f"experiment (fingerprint {run['fingerprint']}): {'; '.join(described)}{more}. "
                              "Pass ckpt_path=<file> to continue one of them on purpose")
    path, theirs = max(matches, key=lambda item: _rank(item[0], item[1], run))
    log.info("ckpt_path=last: resuming %s (run %s, fingerprint %s; %d matching of %d)", path,
             theirs.get("output_dir"), run["fingerprint"], len(matches), len(candidates))
    return path
