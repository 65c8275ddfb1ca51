"""The authors' released checkpoints: load them into this project's network, and convert them to native ones.

An official checkpoint (github.com/JianfeiJ/MVSMamba, ``torch.save({'epoch', 'model', 'optimizer'})``) holds the
state dict of their ``MVSMamba`` under ``model``, maybe with DataParallel's ``module.`` prefix. Their modules and
ours carry the same names and shapes except where the aggregation sits (:data:`KEY_RULES`); the SDM's token layout
is a switch without weights and must be set to "authors" for their weights to compute what they computed.

Command line::

    python -m mvsmamba.checkpoints convert OFFICIAL.ckpt NATIVE.ckpt
    python -m mvsmamba.checkpoints inspect X.ckpt
"""
from __future__ import annotations

import argparse
import functools
import logging
import pickle
import zipfile
from collections import Counter
from pathlib import Path
from typing import Any, Callable, Mapping, Union

import torch
from torch import nn

from mvsmamba.models import MVSMambaNet
from mvsmamba.models.aggregation import MambaAggregation

log = logging.getLogger(__name__)

__all__ = ["CheckpointError", "KEY_RULES", "RELEASE_AGGREGATION", "RELEASE_NETWORK", "build_release_net",
           "checkpoint_kind", "convert_official", "load_checkpoint_weights", "load_official", "official_to_native",
           "read_checkpoint", "restore_network_switches", "to_official"]

PathOrDict = Union[str, Path, Mapping[str, Any]]

#: their release in our network's terms (their scripts/test_dtu.sh: ndepths 32,16,8,4, depth_inter_r 2,1,1,0.5,
#: group_cor_dim 4,4,4,4, attn_temp 2; fpn_base_channel and reg_channel 8)
RELEASE_NETWORK: dict[str, Any] = dict(base_channels=8, num_hypotheses=(32, 16, 8, 4),
                                       interval_ratios=(2.0, 1.0, 1.0, 0.5), groups=(4, 4, 4, 4),
                                       regularizer_channels=8, attention_temperature=2.0)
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
#: state-dict entries that are buffers, not parameters (BatchNorm statistics)
BUFFER_SUFFIXES = ("running_mean", "running_var", "num_batches_tracked")
#: the prefixes of a state dict's keys that tell what wrote it
OFFICIAL_MARKERS = ("feature.cross_mamba.", "feature.self_mamba.")
NATIVE_MARKERS = ("feature.aggregation.",)
#: how many key names an error message lists
SHOWN = 5
#: format tag in the native checkpoints written here (key ``mvsmamba``)
NATIVE_FORMAT_VERSION = 1


class CheckpointError(ValueError):
    """A checkpoint that cannot be read or does not fit; the message names the file, the keys and the kind."""


# ----------------------------------------------------------------------------------------------- reading and kinds

def read_checkpoint(path_or_dict: PathOrDict, map_location: Any = "cpu", allow_pickle: bool = False) -> dict:
    """A checkpoint as a dict; a mapping is returned as it is, a path loaded with tensors-only unpickling.

    allow_pickle: if the tensors-only load refuses the file (a Lightning checkpoint whose hyper-parameters hold
    Hydra partials), unpickle it fully; only for files one trusts (unpickling can run code). Never for official ones.
    """
    if isinstance(path_or_dict, Mapping):
        return dict(path_or_dict)
    path = Path(path_or_dict)
    if not path.is_file():
        raise FileNotFoundError(f"checkpoint {path} does not exist")
    try:
        loaded = torch.load(path, map_location=map_location, weights_only=True)
    except pickle.UnpicklingError as error:
        if not allow_pickle:
            raise CheckpointError(f"{path}: holds objects besides tensors and plain types ({_sniff(path)}); "
                                  f"refused: {str(error).splitlines()[0]}") from None
        log.info("%s holds pickled objects besides tensors; loading it fully", path)
        loaded = _load_fully(path, map_location)
    except (RuntimeError, EOFError, OSError, zipfile.BadZipFile) as error:
        raise CheckpointError(f"{path}: not a readable PyTorch checkpoint (truncated or not a checkpoint at all?): "
                              f"{type(error).__name__}: {str(error).splitlines()[0] if str(error) else ''}") from None
    if not isinstance(loaded, Mapping):
        raise CheckpointError(f"{path}: holds a {type(loaded).__name__}, not a checkpoint dict")
    return dict(loaded)


#: (bytes in a checkpoint's pickle, what they suggest), read without unpickling
PICKLE_MARKERS: tuple[tuple[bytes, str], ...] = (
    (b"pytorch-lightning_version", "it looks like a Lightning checkpoint; of this project: ckpt_format=native"),
    (b"feature.cross_mamba.", "it holds keys of the authors' network"),
    (b"feature.aggregation.", "it holds keys of this project's network"),
)


def _sniff(path: Path) -> str:
    """What the pickle of a torch zip file mentions, for error messages; nothing in it is executed."""
    try:
        with zipfile.ZipFile(path) as archive:
            name = next(n for n in archive.namelist() if n.endswith("data.pkl"))
            data = archive.read(name)
    except (zipfile.BadZipFile, StopIteration, OSError):
        return "not a torch zip file"
    hints = [hint for marker, hint in PICKLE_MARKERS if marker in data]
    return "; ".join(hints) or "no known checkpoint layout"


def _load_fully(path: Path, map_location: Any) -> Any:
    try:
        return torch.load(path, map_location=map_location, weights_only=False)
    except Exception as error:  # noqa: BLE001 - any unpickling failure means the same to the user
        raise CheckpointError(f"{path}: not a readable PyTorch checkpoint: {type(error).__name__}: {error}") from None


def _is_state_dict(value: Any) -> bool:
    return isinstance(value, Mapping) and bool(value) and all(isinstance(v, torch.Tensor) for v in value.values())


def _strip(state: Mapping[str, torch.Tensor], prefix: str) -> dict[str, torch.Tensor]:
    """Drop ``prefix`` from the keys when every key has it (DataParallel's ``module.``, Lightning's ``net.``)."""
    if state and all(k.startswith(prefix) for k in state):
        return {k[len(prefix):]: v for k, v in state.items()}
    return dict(state)


def _has(state: Mapping[str, Any], markers: tuple[str, ...]) -> bool:
    return any(k.startswith(markers) for k in state)


#: (kind, what it is, test on the checkpoint dict), first match wins
CHECKPOINT_KINDS: tuple[tuple[str, str, Callable[[Mapping], bool]], ...] = (
    ("official", "the authors' release (a dict with 'model')",
     lambda c: _is_state_dict(c.get("model")) and _has(_strip(c["model"], "module."), ("feature.", "reg."))),
    ("model-other", "a dict whose 'model' holds the state dict of another network (no 'feature.'/'reg.' keys)",
     lambda c: _is_state_dict(c.get("model"))),
    ("native", "a Lightning checkpoint of this project ('state_dict' with 'net.' keys)",
     lambda c: _is_state_dict(c.get("state_dict")) and all(k.startswith(("net.", "loss.")) for k in c["state_dict"])),
    ("lightning-other", "a Lightning checkpoint of another module ('state_dict' without 'net.' keys)",
     lambda c: _is_state_dict(c.get("state_dict"))),
    ("official-state-dict", "a bare state dict of the authors' network",
     lambda c: _is_state_dict(c) and _has(_strip(c, "module."), OFFICIAL_MARKERS)),
    ("native-state-dict", "a bare state dict of this project's network",
     lambda c: _is_state_dict(c) and _has(_strip(c, "net."), NATIVE_MARKERS)),
    ("state-dict", "a bare state dict of an unknown network", _is_state_dict),
)


def checkpoint_kind(checkpoint: Mapping[str, Any]) -> tuple[str, str]:
    """(kind, description) of a checkpoint dict; kind is one of :data:`CHECKPOINT_KINDS` or "unknown"."""
    for kind, description, test in CHECKPOINT_KINDS:
        if test(checkpoint):
            return kind, description
    keys = ", ".join(repr(k) for k in list(checkpoint)[:SHOWN])
    return "unknown", f"not a checkpoint this project knows (top-level keys {keys or 'none'})"


def _listing(keys: list[str]) -> str:
    shown = ", ".join(keys[:SHOWN])
    return f"{len(keys)} ({shown}{', ...' if len(keys) > SHOWN else ''})"


def _prefix_counts(keys: list[str]) -> str:
    counts = Counter(".".join(k.split(".")[:2]) for k in keys)
    return ", ".join(f"{p}.* x{n}" for p, n in counts.most_common(SHOWN))


# ----------------------------------------------------------------------------------------------- mapping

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
        return _strip(checkpoint["model"], "module.")
    if kind == "official-state-dict":
        return _strip(checkpoint, "module.")
    hint = {"native": " - load it with ckpt_format=native, or pass it to eval's ckpt_path directly",
            "native-state-dict": " - it already has this project's names; load it into MVSMambaNet directly"}
    raise CheckpointError(f"{origin} is not an official MVSMamba checkpoint: it looks like {description}"
                          f"{hint.get(kind, '')}")


def official_to_native(state: Mapping[str, torch.Tensor]) -> tuple[dict[str, torch.Tensor], list[str]]:
    """Their names -> ours by :data:`KEY_RULES`; returns (mapped state dict, keys no rule matches)."""
    return _map_keys(state, source=0, target=1)


def _check_fits(net: nn.Module, state: Mapping[str, torch.Tensor], unmapped: list[str], origin: str,
                looks_like: str, target: str = "the release network") -> None:
    """Raise a CheckpointError naming the unknown, missing and mis-shaped keys, if there are any."""
    expected = net.state_dict()
    unexpected = unmapped + [k for k in state if k not in expected]
    missing = [k for k in expected if k not in state]
    mis_shaped = [f"{k} {tuple(state[k].shape)} vs {tuple(v.shape)}" for k, v in expected.items()
                  if k in state and state[k].shape != v.shape]
    if not (unexpected or missing or mis_shaped):
        return
    problems = []
    if unexpected:
        problems.append(f"unknown keys {_listing(unexpected)} [{_prefix_counts(unexpected)}]")
    if missing:
        problems.append(f"missing keys {_listing(missing)} [{_prefix_counts(missing)}]")
    if mis_shaped:
        problems.append(f"shape mismatches (checkpoint vs network) {_listing(mis_shaped)}")
    guess = looks_like
    if missing and all(k.startswith("feature.aggregation.") for k in missing) and not unexpected:
        guess = ("a network without the Mamba aggregation (the authors' fpn_mamba=False, our aggregation=none), "
                 "a different architecture")
    elif mis_shaped or (unexpected and missing):
        guess = f"{looks_like}, but of a different architecture or configuration than the release"
    raise CheckpointError(f"{origin} does not fit {target}: " + "; ".join(problems)
                          + f". It looks like {guess}.")


def load_official(path_or_dict: PathOrDict, map_location: Any = "cpu", scan_backend: str = "auto") -> MVSMambaNet:
    """The authors' checkpoint (path or dict with ``model``) in this project's network, loaded strictly, eval mode.

    The network is :func:`build_release_net`: the full model (DM at 1/8, SDM at 1/4) with the SDM token layout of
    their code. Unknown, missing or mis-shaped keys raise :class:`CheckpointError` naming them.
    """
    origin = str(path_or_dict) if not isinstance(path_or_dict, Mapping) else "the checkpoint dict"
    checkpoint = read_checkpoint(path_or_dict, map_location)
    state, unmapped = official_to_native(official_state_dict(checkpoint, origin))
    net = build_release_net(scan_backend)
    _check_fits(net, state, unmapped, origin, checkpoint_kind(checkpoint)[1])
    net.load_state_dict(state, strict=True)
    return net.eval()


# ----------------------------------------------------------------------------------------------- release switches

def _aggregation(net: nn.Module) -> nn.Module | None:
    return getattr(getattr(net, "feature", None), "aggregation", None)


def release_mismatches(net: nn.Module) -> list[str]:
    """Settings without weights in which ``net`` differs from the release (the SDM token layout left out)."""
    aggregation = _aggregation(net)
    if not isinstance(aggregation, MambaAggregation):
        return [f"aggregation is {type(aggregation).__name__}, not MambaAggregation"]
    found = {"dm_scales": aggregation.dm_scales, "sdm_scales": aggregation.sdm_scales}
    for name in ("scan", "reference_first", "dynamic", "subgrid_table"):
        found.update({name: getattr(dm, name) for dm in aggregation.dm.values()})
    found.update({name: getattr(net, name, None) for name in ("num_hypotheses", "interval_ratios", "groups")})
    found["attention_temperature"] = getattr(net, "attention_temperature", None)
    expected = {**RELEASE_AGGREGATION, **RELEASE_NETWORK}
    return [f"{name}={value!r} (release: {expected[name]!r})" for name, value in found.items()
            if value != expected[name]]


def _set_sdm_token_layout(net: nn.Module, layout: str, why: str) -> None:
    sdm = getattr(_aggregation(net), "sdm", None)
    if sdm is not None and sdm.token_layout != layout:
        log.warning("SDM token layout %r -> %r (%s)", sdm.token_layout, layout, why)
        sdm.token_layout = layout


def restore_network_switches(net: nn.Module, checkpoint: Mapping[str, Any]) -> None:
    """Apply the weight-less switches a native checkpoint of :func:`convert_official` records (the SDM token
    layout) to ``net``; for a LightningModule's ``on_load_checkpoint``. Checkpoints without them change nothing."""
    layout = checkpoint.get("mvsmamba", {}).get("aggregation", {}).get("sdm_token_layout")
    if layout is not None:
        _set_sdm_token_layout(net, layout, "recorded in the checkpoint")


# ----------------------------------------------------------------------------------------------- writing

def to_official(net: nn.Module) -> dict[str, torch.Tensor]:
    """Our release-configured network's state dict under the authors' names (loads strictly into their MVSMamba)."""
    sdm = getattr(_aggregation(net), "sdm", None)
    if sdm is not None and sdm.token_layout != "authors":
        raise CheckpointError("this network's SDM uses the paper's token layout; the authors' code would compute "
                              "something else with its weights (build it with sdm_token_layout='authors')")
    mismatches = release_mismatches(net)
    if mismatches:
        raise CheckpointError(f"this network is not configured as the release: {'; '.join(mismatches)}")
    state = net.state_dict()
    release = build_release_net()
    _check_fits(release, state, [], "this network", "a network of a different configuration")
    mapped, unmapped = _map_keys(state, source=1, target=0)
    assert not unmapped, unmapped  # _check_fits accepted only the release's keys, all of which a rule maps
    return mapped


def _lightning_version() -> str:
    import lightning

    return lightning.__version__


def convert_official(src: PathOrDict, dst: str | Path) -> Path:
    """Write the authors' checkpoint ``src`` as a native Lightning checkpoint of :class:`MVSMambaModule` at ``dst``.

    The file holds plain types only; ``trainer.test(model, ckpt_path=dst)`` and ``python src/eval.py
    ckpt_path=dst aggregation.sdm_token_layout=authors`` load it. Key ``mvsmamba`` records the release settings.
    It has no optimizer or loop state (and no ``loops`` key, which Lightning would try to restore): fine-tune
    from its weights, do not resume from it.
    """
    from mvsmamba.lit_module import MVSMambaModule  # Lightning only when converting

    checkpoint = read_checkpoint(src)
    net = load_official(checkpoint)
    module = MVSMambaModule(net)
    epoch = checkpoint.get("epoch")
    native = {
        "state_dict": module.state_dict(),
        "pytorch-lightning_version": _lightning_version(),
        "epoch": int(epoch) if isinstance(epoch, int) else 0,
        "global_step": 0,
        "hyper_parameters": dict(module.hparams),
        "mvsmamba": {
            "format_version": NATIVE_FORMAT_VERSION,
            "converted_from": "official",
            "source": str(src) if not isinstance(src, Mapping) else None,
            "official_epoch": epoch if isinstance(epoch, int) else None,
            "network": {k: list(v) if isinstance(v, tuple) else v for k, v in RELEASE_NETWORK.items()},
            "aggregation": {k: list(v) if isinstance(v, tuple) else v for k, v in RELEASE_AGGREGATION.items()},
        },
    }
    dst = Path(dst)
    dst.parent.mkdir(parents=True, exist_ok=True)
    torch.save(native, dst)
    return dst


# ----------------------------------------------------------------------------------------------- the eval hook

def _load_native(net: nn.Module, checkpoint: Mapping[str, Any], origin: str) -> None:
    kind, description = checkpoint_kind(checkpoint)
    if kind == "native":
        state = checkpoint["state_dict"]
    elif kind == "native-state-dict":
        state = checkpoint
    else:
        hint = " - load it with ckpt_format=official" if kind.startswith("official") else ""
        raise CheckpointError(f"{origin} is not a native checkpoint of this project: it looks like {description}{hint}")
    state = {k: v for k, v in _strip(state, "net.").items() if not k.startswith("loss.")}
    _check_fits(net, state, [], origin, description, target="the configured network")
    net.load_state_dict(state, strict=True)
    restore_network_switches(net, checkpoint)


def _load_official_into(net: nn.Module, checkpoint: Mapping[str, Any], origin: str) -> None:
    mismatches = release_mismatches(net)
    if mismatches:
        raise CheckpointError(f"the configured network cannot run the official weights of {origin}: "
                              f"{'; '.join(mismatches)} (use aggregation=dm_sdm and the model's defaults)")
    state, unmapped = official_to_native(official_state_dict(checkpoint, origin))
    _check_fits(net, state, unmapped, origin, checkpoint_kind(checkpoint)[1], target="the configured network")
    net.load_state_dict(state, strict=True)
    _set_sdm_token_layout(net, "authors", "the official weights were trained with it")


#: ckpt_format -> (loader(net, checkpoint, origin), whether the file may be unpickled fully)
CHECKPOINT_FORMATS: dict[str, tuple[Callable[..., None], bool]] = {"native": (_load_native, True),
                                                                   "official": (_load_official_into, False)}


def load_checkpoint_weights(module: nn.Module, path: PathOrDict, ckpt_format: str = "native") -> nn.Module:
    """Load the weights of ``path`` into ``module`` (an :class:`MVSMambaModule` or a bare :class:`MVSMambaNet`).

    ckpt_format "native": a Lightning checkpoint of this project (or our bare state dict); "official": the
    authors' release, mapped by :data:`KEY_RULES` (the SDM token layout is set to theirs; other settings must be
    the release's). Loading is strict; any mismatch raises :class:`CheckpointError`. Returns ``module``.
    """
    if ckpt_format not in CHECKPOINT_FORMATS:
        raise ValueError(f"ckpt_format must be one of {sorted(CHECKPOINT_FORMATS)}, got {ckpt_format!r}")
    net = getattr(module, "net", module)
    origin = str(path) if not isinstance(path, Mapping) else "the checkpoint dict"
    loader, allow_pickle = CHECKPOINT_FORMATS[ckpt_format]
    loader(net, read_checkpoint(path, allow_pickle=allow_pickle), origin)
    return module


# ----------------------------------------------------------------------------------------------- command line

def describe(path: str | Path) -> dict[str, Any]:
    """What ``inspect`` prints: kind, parameter count (BatchNorm statistics left out), epoch, keys."""
    checkpoint = read_checkpoint(path, allow_pickle=True)
    kind, description = checkpoint_kind(checkpoint)
    state_of_kind = {"official": lambda c: c["model"], "native": lambda c: c["state_dict"],
                     "lightning-other": lambda c: c["state_dict"]}
    state = state_of_kind.get(kind, lambda c: c if _is_state_dict(c) else {})(checkpoint)
    parameters = sum(v.numel() for k, v in state.items() if not k.endswith(BUFFER_SUFFIXES))
    info = {"file": str(path), "kind": kind, "what": description, "parameters": parameters, "tensors": len(state),
            "epoch": checkpoint.get("epoch"), "global_step": checkpoint.get("global_step")}
    if "mvsmamba" in checkpoint:
        info["converted_from"] = checkpoint["mvsmamba"].get("converted_from")
        info["official_epoch"] = checkpoint["mvsmamba"].get("official_epoch")
    if "pytorch-lightning_version" in checkpoint:
        info["lightning"] = checkpoint["pytorch-lightning_version"]
    return info


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m mvsmamba.checkpoints", description=__doc__.split("\n\n")[0])
    commands = parser.add_subparsers(dest="command", required=True)
    convert = commands.add_parser("convert", help="official checkpoint -> native Lightning checkpoint")
    convert.add_argument("official", type=Path)
    convert.add_argument("native", type=Path)
    inspect = commands.add_parser("inspect", help="kind, parameter count and epoch of a checkpoint")
    inspect.add_argument("checkpoint", type=Path)
    args = parser.parse_args(argv)
    try:
        if args.command == "convert":
            dst = convert_official(args.official, args.native)
            print(f"wrote {dst}; evaluate with: "
                  f"python src/eval.py ckpt_path={dst} aggregation.sdm_token_layout=authors")
        else:
            for name, value in describe(args.checkpoint).items():
                print(f"{name:>15}: {value:,}" if isinstance(value, int) and not isinstance(value, bool)
                      else f"{name:>15}: {value}")
    except (CheckpointError, FileNotFoundError) as error:
        print(f"error: {error}")
        return 1
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
