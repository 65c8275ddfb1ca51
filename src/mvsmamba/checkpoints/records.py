"""The record every native checkpoint carries under key ``mvsmamba``: the network that made its weights, as config.

Format (version 2)::

    {"format_version": 2,
     "network": {"net": {...}, "aggregation": {...}, "loss": {...}},   # resolved configs with _target_
     "choices": {"aggregation": "sdm", "loss": "ce", "data": "synthetic", ...},
     "data": {"dataset": "mvsmamba.data.dtu.DTUTrainDataset", "n_views": 5},
     "input": {"n_views": 5, "height": 128, "width": 192},             # seen by the first training batch
     "run": {"fingerprint": ..., "experiment": {...}, "output_dir": ..., "job": {...}, "git_commit": ..., ...},
     "content_digest": {"sha256": ..., "written": ...}}                 # added as the file is written

:func:`build_network` rebuilds the network from it alone; :func:`apply_to_config` puts it into an evaluation config
and refuses explicit command-line overrides that contradict it; :func:`recorded_data` names the data it was trained
on (``run.experiment.data``: the evaluation's default). Version 1 (converted official checkpoints of older versions
of this project) recorded only the release settings; :func:`network_of` reads both. The content digest is
:mod:`mvsmamba.checkpoints.digest`'s.
"""
from __future__ import annotations

import logging
from typing import Any, Mapping, Sequence

from hydra.utils import get_class, instantiate
from omegaconf import DictConfig, OmegaConf, open_dict

from mvsmamba.checkpoints.files import CheckpointError
from mvsmamba.runs.identity import describe_differences, differences, with_current_targets

log = logging.getLogger(__name__)

RECORD_KEY = "mvsmamba"
FORMAT_VERSION = 2
#: the parts of a network record, and where each lives in a composed train/eval config
PARTS = {"aggregation": "aggregation", "loss": "loss", "net": "model.net"}
#: the top-level choices a record keeps, for messages
CHOICES = ("aggregation", "loss", "data", "model")


def _container(node: Any) -> Any:
    return OmegaConf.to_container(node, resolve=True) if OmegaConf.is_config(node) else node


def network_config(cfg: DictConfig) -> dict[str, dict]:
    """The resolved network parts of a composed config: ``net`` (without its aggregation), ``aggregation``, ``loss``."""
    net = _container(cfg.model.net)
    net.pop("aggregation", None)
    return {"net": net, "aggregation": _container(cfg.aggregation), "loss": _container(cfg.loss)}


def make_record(cfg: DictConfig, run: Mapping[str, Any], choices: Mapping[str, str] | None = None) -> dict:
    """The record of a run's checkpoints (see the module docstring); ``input`` is added by the module in training."""
    dataset = _container(cfg.data.get("dataset"))
    return {"format_version": FORMAT_VERSION, "network": network_config(cfg),
            "choices": {k: v for k, v in (choices or {}).items() if k in CHOICES},
            "data": {"dataset": dataset.get("_target_") if isinstance(dataset, dict) else dataset,
                     "n_views": cfg.data.get("n_views")}, "run": dict(run)}


def recorded_data(record: Mapping[str, Any]) -> tuple[str | None, dict]:
    """The data group a checkpoint's run chose (``choices.data``: "tiny", "dtu", ...) and the data options it ran
    with (its run's resolved data config, without where the data lay and the evaluation-only keys); (None, {})
    where the record holds none (converted and older checkpoints)."""
    choice = (record.get("choices") or {}).get("data")
    options = ((record.get("run") or {}).get("experiment") or {}).get("data")
    return choice, with_current_targets(dict(options)) if isinstance(options, Mapping) else {}


def trained_view_counts(record: Mapping[str, Any]) -> tuple[int, int] | None:
    """(fewest, most) views per training sample: the recorded data's ``train_options.source_views`` draw plus the
    reference, else the views of the first training batch (``input``); None where the record holds neither."""
    _, options = recorded_data(record)
    drawn = (options.get("train_options") or {}).get("source_views")
    if isinstance(drawn, Mapping) and {"min", "max"} <= drawn.keys():
        return int(drawn["min"]) + 1, int(drawn["max"]) + 1
    seen = (record.get("input") or {}).get("n_views")
    return (int(seen), int(seen)) if seen else None


def describe_view_counts(counts: tuple[int, int]) -> str:
    """(2, 5) -> "2-5", (5, 5) -> "5": :func:`trained_view_counts` for a log line."""
    return str(counts[0]) if counts[0] == counts[1] else f"{counts[0]}-{counts[1]}"


def apply_recorded_options(node: DictConfig, options: Mapping[str, Any], kept: Sequence[str],
                           prefix: str = "") -> list[str]:
    """Set in ``node`` (a data config of the recorded group) the recorded ``options`` that differ from it; keys in
    ``kept`` (dotted, given on the command line) and their parts keep their value, keys the config no longer has
    are left out. Returns the dotted keys set."""
    changed = []
    for key, value in options.items():
        dotted = f"{prefix}{key}"
        if key not in node or value == "???" or any(dotted == k or dotted.startswith(k + ".") for k in kept):
            continue
        if isinstance(value, Mapping) and OmegaConf.is_dict(node._get_node(key)):
            changed += apply_recorded_options(node[key], value, kept, f"{dotted}.")
            continue
        try:
            current = _container(node[key])
        except Exception:  # noqa: BLE001 - an unset or unresolvable value: the recorded one replaces it
            current = None
        if current != value:
            node[key] = value
            changed.append(dotted)
    return changed


def network_of(checkpoint: Mapping[str, Any]) -> dict[str, dict] | None:
    """The network parts a checkpoint records, or None when it records none (older or foreign checkpoints)."""
    record = checkpoint.get(RECORD_KEY)
    if not isinstance(record, Mapping):
        return None
    network = record.get("network")
    if isinstance(network, Mapping) and all(isinstance(network.get(part), Mapping) for part in PARTS):
        return {part: with_current_targets(dict(network[part])) for part in PARTS}
    return None


def describe_network(network: Mapping[str, dict], choices: Mapping[str, str] | None = None) -> str:
    """'aggregation=sdm (MambaAggregation dm_scales=[] sdm_scales=[1]), loss=ce' for messages."""
    aggregation = network["aggregation"]
    name = (choices or {}).get("aggregation")
    settings = " ".join(f"{k}={aggregation[k]}" for k in ("dm_scales", "sdm_scales") if k in aggregation)
    target = str(aggregation.get("_target_", "?")).rsplit(".", 1)[-1]
    loss = (choices or {}).get("loss") or str(network["loss"].get("_target_", "?")).rsplit(".", 1)[-1]
    return f"aggregation={name or target} ({target}{' ' + settings if settings else ''}), loss={loss}"


def build_network(network: Mapping[str, dict], scan_backend: str | None = None):
    """The :class:`~mvsmamba.models.MVSMambaNet` a record describes, with fresh weights."""
    aggregation = dict(network["aggregation"])
    if scan_backend is not None and "scan_backend" in aggregation:
        aggregation["scan_backend"] = scan_backend
    return instantiate({**network["net"], "aggregation": aggregation})


def interchangeable(part: str, node: Mapping[str, Any]) -> tuple[str, ...]:
    """The keys of a network part that may differ from the record (the same computation, another implementation:
    the scan backend): what the aggregation class declares (``INTERCHANGEABLE_OPTIONS``); none for the others."""
    target = node.get("_target_") if part == "aggregation" and isinstance(node, Mapping) else None
    if not isinstance(target, str):
        return ()
    try:
        return tuple(getattr(get_class(target), "INTERCHANGEABLE_OPTIONS", ()))
    except Exception:  # noqa: BLE001 - a class that no longer exists: nothing is interchangeable
        return ()


def _without(node: Mapping[str, Any], part: str) -> dict:
    return {k: v for k, v in node.items() if k not in interchangeable(part, node)}


def fusion_threshold(record: Mapping[str, Any] | None, n_views: int) -> tuple[float, int] | None:
    """The ranking-confidence threshold the checkpoint's record holds for fusing maps of ``n_views`` views, and
    the view count it was calibrated at (the largest at most ``n_views``, else the smallest), or None where the
    record holds none (``record["fusion"]["thresholds"]``, written by ``mvsmamba-fusion-thresholds``)."""
    thresholds = ((record or {}).get("fusion") or {}).get("thresholds") or {}
    counts = sorted(int(v) for v in thresholds)
    if not counts:
        return None
    views = max((v for v in counts if v <= int(n_views)), default=counts[0])
    return float(thresholds[str(views)]), views


def override_key(override: str) -> str | None:
    """The config key an override string sets ('aggregation', 'aggregation.dm_scales', 'data.root'), or None for
    deletions (``~key``) and strings that set nothing."""
    text = override.lstrip("+")
    if text.startswith("~") or "=" not in text:
        return None
    return text.split("=", 1)[0].split("@", 1)[0]


def _part_of(key: str) -> tuple[str, str] | None:
    """(part, key inside it) for a config key inside the network ('' for the whole part), else None."""
    for prefix, part in (("model.net.aggregation", "aggregation"), ("model.loss", "loss"),
                         ("aggregation", "aggregation"), ("loss", "loss"), ("model.net", "net")):
        if key == prefix or key.startswith(prefix + "."):
            return part, key[len(prefix) + 1:]
    return None


def _lookup(node: Any, dotted: str) -> Any:
    for name in filter(None, dotted.split(".")):
        if not isinstance(node, Mapping) or name not in node:
            return None
        node = node[name]
    return node


def contradictions(cfg: DictConfig, network: Mapping[str, dict], overrides: Sequence[str]) -> list[str]:
    """The command-line overrides whose values in ``cfg`` differ from the checkpoint's ``network``:
    ['aggregation.dm_scales=[0] (checkpoint: [])', ...]; interchangeable keys (the scan backend) never count."""
    composed = network_config(cfg)
    found = []
    for override in overrides:
        key = override_key(override)
        located = _part_of(key) if key else None
        if located is None:
            continue
        part, inner = located
        if inner.split(".")[0] in interchangeable(part, composed[part]):
            continue
        ours, theirs = _lookup(composed[part], inner), _lookup(network[part], inner)
        if inner == "" or isinstance(ours, Mapping):
            diff = differences(_without(ours, part) if inner == "" else ours,
                               _without(theirs or {}, part) if inner == "" else theirs or {})
            if diff:
                found.append(f"{override} ({describe_differences(diff, 'checkpoint')})")
        elif ours != theirs:
            found.append(f"{override} (checkpoint: {theirs!r})")
    return found


def apply_to_config(cfg: DictConfig, network: Mapping[str, dict], overrides: Sequence[str], origin: str,
                    choices: Mapping[str, str] | None = None) -> None:
    """Make ``cfg`` build the recorded network: raise a one-line CheckpointError when a command-line override
    contradicts it; interchangeable settings given on the command line (the scan backend) are kept. ``choices``:
    the config names the checkpoint records, for the message."""
    conflicts = contradictions(cfg, network, overrides)
    if conflicts:
        raise CheckpointError(f"{origin} records its network ({describe_network(network, choices)}), which "
                              f"{'these overrides contradict' if len(conflicts) > 1 else 'this override contradicts'}"
                              f": {'; '.join(conflicts)}. Drop them: the checkpoint rebuilds its own network")
    composed = network_config(cfg)
    with open_dict(cfg):
        for part, where in PARTS.items():
            kept = {k: composed[part][k] for k in interchangeable(part, network[part]) if k in composed[part]}
            value = {**network[part], **kept}
            if part == "net":
                for key, item in value.items():
                    cfg.model.net[key] = item
            else:
                OmegaConf.update(cfg, where, value, merge=False, force_add=True)
