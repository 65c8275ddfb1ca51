"""This project's checkpoints: load their weights, rebuild the network they record, and check that a checkpoint is
the one a run may resume before the trainer starts."""
from __future__ import annotations

import logging
from pathlib import Path
from typing import Any, Callable, Mapping

from torch import nn

from mvsmamba.checkpoints.files import (CheckpointError, PathOrDict, check_fits, checkpoint_kind, read_checkpoint,
                                        strip_prefix)
from mvsmamba.checkpoints.official import load_official_into, restore_network_switches
from mvsmamba.checkpoints.records import RECORD_KEY, build_network, describe_network, network_of
from mvsmamba.models.confidence_head import LEARNED_HEAD
from mvsmamba.runs.identity import describe_differences, differences

log = logging.getLogger(__name__)


def native_state_dict(checkpoint: Mapping[str, Any], origin: str) -> dict:
    """The network's state dict of a native checkpoint (or of our bare state dict), without ``net.``/``loss.``."""
    kind, description = checkpoint_kind(checkpoint)
    if kind == "native":
        state = checkpoint["state_dict"]
    elif kind == "native-state-dict":
        state = checkpoint
    else:
        hint = " - load it with ckpt_format=official" if kind.startswith("official") else ""
        raise CheckpointError(f"{origin} is not a native checkpoint of this project: it looks like {description}{hint}")
    return {k: v for k, v in strip_prefix(state, "net.").items() if not k.startswith("loss.")}


def _recorded_as(checkpoint: Mapping[str, Any]) -> str:
    network = network_of(checkpoint)
    if network is None:
        return checkpoint_kind(checkpoint)[1]
    return f"a checkpoint of {describe_network(network, checkpoint[RECORD_KEY].get('choices'))}"


#: where a network keeps its learned confidence head (fitted after training: mvsmamba.training.confidence_fit)
HEAD_PREFIX = "confidence_head."


def without_head(net: nn.Module, state: Mapping[str, Any], prefix: str = "") -> dict:
    """``state`` without the learned confidence head's entries (under ``prefix + HEAD_PREFIX``) where ``net`` has
    none: the head is fitted after training, so a run that resumes or starts from a checkpoint with one trains
    without it (and fits its own when it ends); a network that has one keeps them."""
    if getattr(net, "confidence_head", None) is not None:
        return dict(state)
    return {k: v for k, v in state.items() if not k.startswith(prefix + HEAD_PREFIX)}


def load_native_into(net: nn.Module, checkpoint: Mapping[str, Any], origin: str) -> None:
    state = without_head(net, native_state_dict(checkpoint, origin))
    check_fits(net, state, [], origin, _recorded_as(checkpoint), target="the configured network")
    net.load_state_dict(state, strict=True)
    restore_network_switches(net, checkpoint)


#: ckpt_format -> (loader(net, checkpoint, origin), whether the file may be unpickled fully)
CHECKPOINT_FORMATS: dict[str, tuple[Callable[..., None], bool]] = {"native": (load_native_into, True),
                                                                   "official": (load_official_into, False)}


def load_checkpoint_weights(module: nn.Module, path: PathOrDict, ckpt_format: str = "native",
                            origin: str | None = None) -> nn.Module:
    """Load the weights of ``path`` into ``module`` (an :class:`MVSMambaModule` or a bare :class:`MVSMambaNet`).

    ckpt_format "native": a Lightning checkpoint of this project (or our bare state dict); "official": the
    authors' release, mapped by :data:`~mvsmamba.checkpoints.official.KEY_RULES` (the SDM token layout is set to
    theirs; other settings must be the release's). Loading is strict; any mismatch raises :class:`CheckpointError`.
    ``origin`` names a checkpoint given as a dict in messages.
    """
    if ckpt_format not in CHECKPOINT_FORMATS:
        raise ValueError(f"ckpt_format must be one of {sorted(CHECKPOINT_FORMATS)}, got {ckpt_format!r}")
    net = getattr(module, "net", module)
    origin = origin or (str(path) if not isinstance(path, Mapping) else "the checkpoint dict")
    loader, allow_pickle = CHECKPOINT_FORMATS[ckpt_format]
    loader(net, read_checkpoint(path, allow_pickle=allow_pickle), origin)
    return module


def load_network(path: PathOrDict, scan_backend: str | None = None) -> nn.Module:
    """The network a native checkpoint records, with its weights, in eval mode: no config needed.

    ``scan_backend`` replaces the recorded one (the same scan computed another way). A checkpoint without a network
    record (older versions of this project, bare state dicts) raises :class:`CheckpointError`.
    """
    origin = str(path) if not isinstance(path, Mapping) else "the checkpoint dict"
    checkpoint = read_checkpoint(path, allow_pickle=True)
    network = network_of(checkpoint)
    if network is None:
        raise CheckpointError(f"{origin} records no network ({checkpoint_kind(checkpoint)[1]}); build the network "
                              "from its config and use load_checkpoint_weights")
    net = build_network(network, scan_backend)
    load_native_into(net, checkpoint, origin)
    return net.eval()


def check_resumable(path: str | Path, net: nn.Module, network: Mapping[str, dict],
                    needs_training_state: bool = True, checkpoint: Mapping[str, Any] | None = None) -> dict:
    """Before a trainer resumes ``path`` (or starts from its weights: ``needs_training_state=False``): it must be
    an undamaged native checkpoint whose weights fit ``net``, whose recorded network (if any) is ``network`` (the
    run's own, scan backend aside) and, to resume, with loop state. ``checkpoint``: its contents, where the caller
    has read it already. Returns the checkpoint's record (empty for older checkpoints); raises a one-line
    :class:`CheckpointError` otherwise."""
    checkpoint = checkpoint if checkpoint is not None else read_checkpoint(path, allow_pickle=True)
    kind, description = checkpoint_kind(checkpoint)
    what = "ckpt_path" if needs_training_state else "init_from"
    if kind != "native":
        hint = (" (the authors' release: convert it with mvsmamba-checkpoints convert)"
                if kind == "official" else "")
        raise CheckpointError(f"{what}={path} cannot be used: it is {description}{hint}")
    recorded = network_of(checkpoint)
    if recorded is not None:
        ignore = {"aggregation": ("scan_backend",)}
        if recorded.get("net", {}).get("ranking_confidence") == LEARNED_HEAD:  # fitted after training: not trained
            ignore["net"] = ("ranking_confidence",)
        diff = {}
        for part in recorded:
            theirs = {k: v for k, v in recorded[part].items() if k not in ignore.get(part, ())}
            ours = {k: v for k, v in network[part].items() if k not in ignore.get(part, ())}
            diff.update({f"{part}.{k}": v for k, v in differences(ours, theirs).items()})
        if diff:
            raise CheckpointError(
                f"{what}={path} holds {describe_network(recorded, checkpoint[RECORD_KEY].get('choices'))}, "
                f"not the network this run configures ({describe_differences(diff, 'checkpoint')}): resume it with "
                "the overrides it was trained with (its run folder's .hydra/overrides.yaml)")
    check_fits(net, without_head(net, native_state_dict(checkpoint, str(path))), [], str(path),
               _recorded_as(checkpoint), target="the configured network")
    if needs_training_state and "loops" not in checkpoint:
        raise CheckpointError(f"ckpt_path={path} holds weights but no training state (a converted or exported "
                              "checkpoint): evaluate it with eval.py, or start from its weights with init_from=")
    return dict(checkpoint.get(RECORD_KEY) or {})
