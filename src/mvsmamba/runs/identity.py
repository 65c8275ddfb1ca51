"""What defines an experiment: the resolved config without the keys that only say where or how it runs.

Two runs with the same :func:`fingerprint` train the same network on the same data in the same way, so one may
resume the other's checkpoint; any other difference (aggregation, loss, seed, schedule, data options) makes them
different experiments. :data:`NOT_THE_EXPERIMENT` lists what is left out, with the reason in a word.
"""
from __future__ import annotations

import hashlib
import json
from typing import Any, Iterator, Mapping

from omegaconf import DictConfig, OmegaConf

#: dotted keys (and everything below them) that do not change what a run computes
NOT_THE_EXPERIMENT: tuple[str, ...] = (
    "ckpt_path", "ckpt_format",                      # where it resumes from
    "paths", "hydra", "task_name",                   # where it writes
    "logger", "callbacks", "extras", "tags",         # what it reports
    "test", "test_views", "eval", "retain_freed_memory",  # what it does after training, memory policy
    "cpu_threads", "optimized_metric",               # how many threads, what a search optimises
    "data.root", "data.num_workers", "data.check_files",  # where the data lies, how it is read
    "data.eval_n_views", "data.eval_batch_size",     # evaluation only
    "trainer.devices", "trainer.accelerator", "trainer.num_nodes", "trainer.strategy", "trainer.default_root_dir",
    "trainer.enable_progress_bar", "trainer.log_every_n_steps", "trainer.plugins",
    "trainer.enable_model_summary", "trainer.profiler",  # what it prints
    "aggregation.scan_backend", "model.net.aggregation.scan_backend",  # the same scan, another implementation
)


#: Lightning Trainer arguments at their own defaults (``inspect.signature(Trainer)``; a test holds them equal). The
#: trainer configs declare them so that ``trainer.<key>=...`` needs no ``+``; at these values a key says nothing a
#: config without it would not, so it is no part of the experiment: runs from before the keys were declared are
#: the same experiment as runs after (resume, report).
TRAINER_DEFAULTS: dict[str, Any] = {
    "strategy": "auto", "num_nodes": 1, "min_epochs": None, "max_steps": -1, "min_steps": None, "max_time": None,
    "limit_train_batches": None, "limit_val_batches": None, "limit_test_batches": None,
    "limit_predict_batches": None, "overfit_batches": 0.0, "fast_dev_run": False, "check_val_every_n_epoch": 1,
    "val_check_interval": None, "accumulate_grad_batches": 1, "gradient_clip_val": None,
    "gradient_clip_algorithm": None, "benchmark": None, "inference_mode": True, "use_distributed_sampler": True,
    "sync_batchnorm": False, "reload_dataloaders_every_n_epochs": 0, "detect_anomaly": False, "barebones": False,
    "enable_checkpointing": None,
}


#: classes that moved or were renamed (old dotted path or prefix -> new): what a record written before names by the
#: old path. Records are read through :func:`with_current_targets`, so such checkpoints still build, and their runs
#: keep the fingerprint of the same experiment today (resume, report).
MOVED_TARGETS: dict[str, str] = {
    "mvsmamba.data.synthetic.generator.": "mvsmamba.synthetic.dtu_like.",
    "mvsmamba.data.synthetic.": "mvsmamba.synthetic.",
    "mvsmamba.testing.": "mvsmamba.synthetic.",
    "mvsmamba.ssm.selective_scan.": "mvsmamba.ssm.scan_backends.",
    "mvsmamba.models.losses.CrossEntropyLoss": "mvsmamba.models.losses.DepthCrossEntropyLoss",
    "mvsmamba.models.losses.L1Loss": "mvsmamba.models.losses.DepthL1Loss",
}
_MOVES_LONGEST_FIRST = sorted(MOVED_TARGETS.items(), key=lambda item: -len(item[0]))


def current_target(name: str) -> str:
    """Today's dotted path of a class a record names (``name`` itself when it did not move)."""
    for old, new in _MOVES_LONGEST_FIRST:
        if name == old or (old.endswith(".") and name.startswith(old)):
            return new + name[len(old):]
    return name


def with_current_targets(node: Any) -> Any:
    """``node`` (a recorded config: mappings, lists, scalars) with every ``_target_`` and ``dataset`` class path
    renamed by :data:`MOVED_TARGETS`; a copy where anything changed."""
    if isinstance(node, Mapping):
        return {key: current_target(value) if key in ("_target_", "dataset") and isinstance(value, str)
                else with_current_targets(value) for key, value in node.items()}
    if isinstance(node, list):
        return [with_current_targets(value) for value in node]
    return node


def without_trainer_defaults(experiment: Mapping[str, Any]) -> dict[str, Any]:
    """``experiment`` without the ``trainer`` keys whose value is :data:`TRAINER_DEFAULTS`' (absent and default
    are one experiment)."""
    trainer = experiment.get("trainer")
    if not isinstance(trainer, Mapping):
        return dict(experiment)
    kept = {k: v for k, v in trainer.items()
            if not (k in TRAINER_DEFAULTS and v == TRAINER_DEFAULTS[k] and type(v) is type(TRAINER_DEFAULTS[k]))}
    return {**experiment, "trainer": kept}


def _excluded(key: str, skip: tuple[str, ...] = NOT_THE_EXPERIMENT) -> bool:
    return any(key == left_out or key.startswith(left_out + ".") for left_out in skip)


def _prune(node: Any, prefix: str, skip: tuple[str, ...] = NOT_THE_EXPERIMENT) -> Any:
    """``node`` without the ``skip`` keys below ``prefix`` (a dotted path ending in '.', or '')."""
    if isinstance(node, Mapping):
        return {str(k): _prune(v, f"{prefix}{k}.", skip) for k, v in node.items()
                if not _excluded(f"{prefix}{k}", skip)}
    if isinstance(node, list):
        return [_prune(v, prefix, skip) for v in node]
    return node


def _derived(node: Any) -> bool:
    """A value that only copies another key of the config (``${seed}``, ``${aggregation}``): that key counts."""
    return isinstance(node, str) and node.startswith("${") and node.endswith("}") and ":" not in node


def _own(node: Any) -> Any:
    """The unresolved config without the keys that copy other keys."""
    if isinstance(node, Mapping):
        return {k: _own(v) for k, v in node.items() if not _derived(v)}
    if isinstance(node, list):
        return [_own(v) for v in node]
    return node


def _resolve_like(own: Any, resolved: Any) -> Any:
    """``resolved`` restricted to the keys ``own`` keeps."""
    if isinstance(own, Mapping) and isinstance(resolved, Mapping):
        return {k: _resolve_like(v, resolved.get(k)) for k, v in own.items()}
    return resolved


def experiment_config(cfg: DictConfig) -> dict[str, Any]:
    """The resolved config minus :data:`NOT_THE_EXPERIMENT` and minus keys that copy another key (plain types,
    ``???`` for unset mandatory values)."""
    record = {}
    for key in cfg:
        if _excluded(str(key)):
            continue
        node = cfg._get_node(key)
        if OmegaConf.is_config(node):
            own = _own(OmegaConf.to_container(node, resolve=False))
            value = _resolve_like(own, OmegaConf.to_container(node, resolve=True, throw_on_missing=False))
        else:
            if _derived(OmegaConf.to_container(cfg, resolve=False).get(key)):
                continue
            value = cfg.get(key)
        record[str(key)] = _prune(value, f"{key}.")
    return record


def fingerprint(experiment: Mapping[str, Any], without: tuple[str, ...] = ()) -> str:
    """16 hex digits of SHA-256 over the experiment config (key order does not matter); ``without``: dotted keys
    left out first (``("seed",)``: what runs of one experiment at several seeds share). Trainer keys at Lightning's
    defaults do not count (:func:`without_trainer_defaults`), so an older record's experiment gives the fingerprint
    it would get today."""
    experiment = without_trainer_defaults(with_current_targets(experiment))
    if without:
        experiment = _prune(experiment, "", skip=without)
    text = json.dumps(experiment, sort_keys=True, default=str, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def _flatten(node: Any, prefix: str = "") -> Iterator[tuple[str, Any]]:
    if isinstance(node, Mapping) and node:
        for key, value in node.items():
            yield from _flatten(value, f"{prefix}{key}.")
    else:
        yield prefix[:-1], node


def leaves(config: Mapping[str, Any], without: tuple[str, ...] = ()) -> dict[str, Any]:
    """{dotted key: value} of every leaf of ``config`` (lists and empty mappings are leaves), the ``without`` keys
    left out."""
    return dict(_flatten(_prune(config, "", skip=without) if without else config))


def in_experiment(key: str) -> bool:
    """Whether the dotted ``key`` (an override's: ``model.optimizer.lr``, ``hydra/launcher``) is part of the
    experiment, i.e. not under :data:`NOT_THE_EXPERIMENT`."""
    return not _excluded(key.lstrip("+~").replace("/", "."))


def differences(ours: Mapping[str, Any], theirs: Mapping[str, Any]) -> dict[str, tuple[Any, Any]]:
    """{dotted key: (our value, their value)} for every leaf that differs (missing leaves are None)."""
    a, b = (leaves(without_trainer_defaults(with_current_targets(config))) for config in (ours, theirs))
    return {key: (a.get(key), b.get(key)) for key in sorted(a.keys() | b.keys()) if a.get(key) != b.get(key)}


def describe_differences(diff: Mapping[str, tuple[Any, Any]], theirs: str = "theirs", shown: int = 4) -> str:
    """'seed 1 (theirs 0), aggregation.dm_scales [0] (theirs [])' for :func:`differences` output (ours first,
    ``theirs`` naming the other side); the first ``shown``, then how many more."""
    parts = [f"{key} {a!r} ({theirs} {b!r})" for key, (a, b) in list(diff.items())[:shown]]
    if len(diff) > shown:
        parts.append(f"{len(diff) - shown} more")
    return ", ".join(parts)
