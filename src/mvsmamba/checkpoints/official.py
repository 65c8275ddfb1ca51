"""The authors' released checkpoints: load them into this project's network, and convert them to native ones.

An official checkpoint (github.com/JianfeiJ/MVSMamba, ``torch.save({'epoch', 'model', 'optimizer'})``) holds the
state dict of their ``MVSMamba`` under ``model``, maybe with DataParallel's ``module.`` prefix. Their modules and
ours carry the same names and shapes except where the aggregation sits (:data:`KEY_RULES`). What the weights cannot
show, :class:`MambaAggregation` declares (``WEIGHT_FREE_OPTIONS``): each must be the release's
(:func:`release_mismatches`), but the scan backend (interchangeable) and the SDM's token layout, which the loaders
set to "authors" for their weights to compute what they computed.
"""
from __future__ import annotations

import functools
import importlib.metadata
import inspect
import logging
from pathlib import Path
from typing import Any, Mapping

import torch
from torch import nn

from mvsmamba.checkpoints.files import (CheckpointError, PathOrDict, check_fits, checkpoint_kind, read_checkpoint,
                                        strip_prefix)
from mvsmamba.checkpoints.digest import stamp
from mvsmamba.checkpoints.records import FORMAT_VERSION, RECORD_KEY
from mvsmamba.models import MVSMambaNet
from mvsmamba.models.aggregation import MambaAggregation

log = logging.getLogger(__name__)

#: their release in our network's terms (their scripts/test_dtu.sh: ndepths 32,16,8,4, depth_inter_r 2,1,1,0.5,
#: group_cor_dim 4,4,4,4, attn_temp 2; fpn_base_channel and reg_channel 8; their cascade never clamps its ranges)
RELEASE_NETWORK: dict[str, Any] = dict(base_channels=8, num_hypotheses=(32, 16, 8, 4),
                                       interval_ratios=(2.0, 1.0, 1.0, 0.5), groups=(4, 4, 4, 4),
                                       regularizer_channels=8, attention_temperature=2.0, clamp_to_range=False)
#: their FPN4: one DM on the 1/8 encoder feature, one SDM on the 1/4 decoder feature, MLPs, four blocks each
RELEASE_AGGREGATION: dict[str, Any] = dict(dm_scales=(0,), sdm_scales=(1,), mlp=True, shared=False, scan="mvsmamba",
                                           reference_first=True, dynamic=True, subgrid_table="released",
                                           sdm_token_layout="authors")

#: (their prefix, our prefix), most specific first; every tensor keeps its shape (checked when loading)
KEY_RULES: tuple[tuple[str, str], ...] = (
    ("feature.cross_mamba.", "feature.aggregation.dm.0."),
    ("feature.self_mamba.", "feature.aggregation.sdm."),
    ("feature.", "feature."),
    ("reg.", "reg."),
)

def build_release_net(scan_backend: str = "auto") -> MVSMambaNet:
    """This project's network configured as the authors' release (:data:`RELEASE_NETWORK`,
    :data:`RELEASE_AGGREGATION`), with random weights."""
    aggregation = functools.partial(MambaAggregation, **RELEASE_AGGREGATION, scan_backend=scan_backend)
    return MVSMambaNet(aggregation=aggregation, **RELEASE_NETWORK)


def _map_keys(state: Mapping[str, torch.Tensor], source: int, target: int) -> tuple[dict, list[str]]:
    mapped, unmapped = {}, []
    for key, value in state.items():
        rule = next((r for r in KEY_RULES if key.startswith(r[source])), None)
        if rule is None:
            unmapped.append(key)
        else:
            mapped[rule[target] + key[len(rule[source]):]] = value
    return mapped, unmapped


def official_state_dict(checkpoint: Mapping[str, Any], origin: str = "checkpoint") -> dict[str, torch.Tensor]:
    """Their state dict from an official checkpoint (or a bare state dict of theirs), without ``module.``."""
    kind, description = checkpoint_kind(checkpoint)
    if kind == "official":
        return strip_prefix(checkpoint["model"], "module.")
    if kind == "official-state-dict":
        return strip_prefix(checkpoint, "module.")
    hint = {"native": " - load it with ckpt_format=native, or pass it to eval's ckpt_path directly",
            "native-state-dict": " - it already has this project's names; load it into MVSMambaNet directly"}
    raise CheckpointError(f"{origin} is not an official MVSMamba checkpoint: it looks like {description}"
                          f"{hint.get(kind, '')}")


def official_to_native(state: Mapping[str, torch.Tensor]) -> tuple[dict[str, torch.Tensor], list[str]]:
    """Their names -> ours by :data:`KEY_RULES`; returns (mapped state dict, keys no rule matches)."""
    return _map_keys(state, source=0, target=1)


def load_official(path_or_dict: PathOrDict, map_location: Any = "cpu", scan_backend: str = "auto") -> MVSMambaNet:
    """The authors' checkpoint (path or dict with ``model``) in this project's network, loaded strictly, eval mode.

    The network is :func:`build_release_net`: the full model (DM at 1/8, SDM at 1/4) with the SDM token layout of
    their code. Unknown, missing or mis-shaped keys raise :class:`CheckpointError` naming them.
    """
    origin = str(path_or_dict) if not isinstance(path_or_dict, Mapping) else "the checkpoint dict"
    checkpoint = read_checkpoint(path_or_dict, map_location)
    state, unmapped = official_to_native(official_state_dict(checkpoint, origin))
    net = build_release_net(scan_backend)
    check_fits(net, state, unmapped, origin, checkpoint_kind(checkpoint)[1])
    net.load_state_dict(state, strict=True)
    return net.eval()



def _aggregation(net: nn.Module) -> nn.Module | None:
    return getattr(getattr(net, "feature", None), "aggregation", None)


#: the weight-free option the loaders set themselves: the release's weights need the SDM token layout of their code
SET_BY_LOADER = ("sdm_token_layout",)


def release_aggregation() -> dict[str, Any]:
    """Every option of :class:`MambaAggregation` as the release has it: the class's defaults, then
    :data:`RELEASE_AGGREGATION`."""
    defaults = {name: p.default for name, p in inspect.signature(MambaAggregation).parameters.items()
                if p.default is not inspect.Parameter.empty}
    return {**defaults, **RELEASE_AGGREGATION}


def release_mismatches(net: nn.Module) -> list[str]:
    """Settings in which ``net`` differs from the release that its weights cannot show: the aggregation's
    ``WEIGHT_FREE_OPTIONS`` (but the interchangeable ones and :data:`SET_BY_LOADER`), its DM scales (for a plainer
    message than the weights') and the cascade's settings."""
    aggregation = _aggregation(net)
    if not isinstance(aggregation, MambaAggregation):
        return [f"aggregation is {type(aggregation).__name__}, not MambaAggregation"]
    variant = type(aggregation)
    compared = ["dm_scales", *(name for name in variant.WEIGHT_FREE_OPTIONS
                               if name not in variant.INTERCHANGEABLE_OPTIONS and name not in SET_BY_LOADER)]
    found = {name: getattr(aggregation, name) for name in compared}
    found.update({name: getattr(net, name, None) for name in ("num_hypotheses", "interval_ratios", "groups")})
    found["attention_temperature"] = getattr(net, "attention_temperature", None)
    found["clamp_to_range"] = getattr(net, "clamp_to_range", False)
    expected = {**release_aggregation(), **RELEASE_NETWORK}
    return [f"{name}={value!r} (release: {expected[name]!r})" for name, value in found.items()
            if value != expected[name]]


def _set_sdm_token_layout(net: nn.Module, layout: str, why: str) -> None:
    aggregation = _aggregation(net)
    if isinstance(aggregation, MambaAggregation) and aggregation.sdm is not None \
            and aggregation.sdm_token_layout != layout:
        log.warning("SDM token layout %r -> %r (%s)", aggregation.sdm_token_layout, layout, why)
        aggregation.sdm_token_layout = layout


def restore_network_switches(net: nn.Module, checkpoint: Mapping[str, Any]) -> None:
    """Apply the weight-less switches a native checkpoint records that a loader may have changed
    (:data:`SET_BY_LOADER`: the SDM token layout) to ``net``; for a LightningModule's ``on_load_checkpoint``.
    Checkpoints without them change nothing."""
    record = checkpoint.get(RECORD_KEY, {})
    aggregation = (record.get("network") or {}).get("aggregation") or record.get("aggregation") or {}
    layout = aggregation.get("sdm_token_layout")
    if layout is not None:
        _set_sdm_token_layout(net, layout, "recorded in the checkpoint")


def to_official(net: nn.Module) -> dict[str, torch.Tensor]:
    """Our release-configured network's state dict under the authors' names (loads strictly into their MVSMamba)."""
    aggregation = _aggregation(net)
    if isinstance(aggregation, MambaAggregation) and aggregation.sdm is not None \
            and aggregation.sdm_token_layout != "authors":
        raise CheckpointError("this network's SDM uses the paper's token layout; the authors' code would compute "
                              "something else with its weights (build it with sdm_token_layout='authors')")
    mismatches = release_mismatches(net)
    if mismatches:
        raise CheckpointError(f"this network is not configured as the release: {'; '.join(mismatches)}")
    state = net.state_dict()
    release = build_release_net()
    check_fits(release, state, [], "this network", "a network of a different configuration")
    mapped, unmapped = _map_keys(state, source=1, target=0)
    assert not unmapped, unmapped  # _check_fits accepted only the release's keys, all of which a rule maps
    return mapped


def release_network() -> dict[str, dict]:
    """The release as a network record (see :mod:`mvsmamba.checkpoints.records`): what a converted checkpoint builds."""
    plain = lambda settings: {k: list(v) if isinstance(v, tuple) else v for k, v in settings.items()}  # noqa: E731
    return {"net": {"_target_": "mvsmamba.models.MVSMambaNet", **plain(RELEASE_NETWORK)},
            "aggregation": {"_target_": "mvsmamba.models.aggregation.MambaAggregation", "_partial_": True,
                            **plain(RELEASE_AGGREGATION), "scan_backend": "auto"},
            "loss": {"_target_": "mvsmamba.models.losses.DepthCrossEntropyLoss", "stage_weights": [1.0, 1.0, 1.0, 1.0]}}


def convert_official(src: PathOrDict, dst: str | Path) -> Path:
    """Write the authors' checkpoint ``src`` as a native Lightning checkpoint of :class:`MVSMambaModule` at ``dst``.

    The file holds plain types only and records the release network (:func:`release_network`), so ``python
    src/eval.py ckpt_path=dst`` rebuilds it with no override, and ``trainer.test(model, ckpt_path=dst)`` loads it.
    It has no optimizer or loop state (and no ``loops`` key, which Lightning would try to restore): fine-tune
    from its weights, do not resume from it.
    """
    checkpoint = read_checkpoint(src)
    net = load_official(checkpoint)
    epoch = checkpoint.get("epoch")
    network = release_network()
    native = {
        # the LightningModule's state dict: the network under "net." (the loss has no state)
        "state_dict": {f"net.{k}": v for k, v in net.state_dict().items()},
        "pytorch-lightning_version": importlib.metadata.version("lightning"),
        "epoch": int(epoch) if isinstance(epoch, int) else 0,
        "global_step": 0,
        "hyper_parameters": {"max_nonfinite_in_a_row": 5, "network": network},
        RECORD_KEY: {
            "format_version": FORMAT_VERSION,
            "network": network,
            "choices": {"aggregation": "dm_sdm", "loss": "ce"},
            "converted_from": "official",
            "source": str(src) if not isinstance(src, Mapping) else None,
            "official_epoch": epoch if isinstance(epoch, int) else None,
        },
    }
    dst = Path(dst)
    dst.parent.mkdir(parents=True, exist_ok=True)
    torch.save(stamp(native), dst)
    return dst


def load_official_into(net: nn.Module, checkpoint: Mapping[str, Any], origin: str) -> None:
    """Load an official checkpoint's weights into a release-configured ``net`` (the SDM token layout set to theirs)."""
    mismatches = release_mismatches(net)
    if mismatches:
        raise CheckpointError(f"the configured network cannot run the official weights of {origin}: "
                              f"{'; '.join(mismatches)} (use aggregation=dm_sdm and the model's defaults)")
    state, unmapped = official_to_native(official_state_dict(checkpoint, origin))
    check_fits(net, state, unmapped, origin, checkpoint_kind(checkpoint)[1], target="the configured network")
    net.load_state_dict(state, strict=True)
    _set_sdm_token_layout(net, "authors", "the official weights were trained with it")
