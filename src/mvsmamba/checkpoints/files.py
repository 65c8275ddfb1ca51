"""Reading checkpoint files and telling what they are, before anything is built from them.

:func:`read_checkpoint` never hands an unreadable file to the caller: an empty, text, JSON, truncated or foreign file
is a :class:`CheckpointError` saying what the file is. :func:`checkpoint_kind` tells the layouts apart (this
project's Lightning checkpoints, the authors' release, bare state dicts), and :func:`check_fits` names the unknown,
missing and mis-shaped keys of a state dict that does not fit a network.
"""
from __future__ import annotations

import json
import logging
import pickle
import zipfile
from collections import Counter
from pathlib import Path
from typing import Any, Callable, Mapping, Union

import torch
from torch import nn

log = logging.getLogger(__name__)

PathOrDict = Union[str, Path, Mapping[str, Any]]

#: state-dict entries that are buffers, not parameters (BatchNorm statistics)
BUFFER_SUFFIXES = ("running_mean", "running_var", "num_batches_tracked")
#: the prefixes of a state dict's keys that tell what wrote it
OFFICIAL_MARKERS = ("feature.cross_mamba.", "feature.self_mamba.")
NATIVE_MARKERS = ("feature.aggregation.",)
#: how many key names an error message lists
SHOWN = 5


class CheckpointError(ValueError):
    """A checkpoint that cannot be read or does not fit; the message names the file, the keys and the kind."""


# ----------------------------------------------------------------------------------------------- what a file is

#: (leading bytes, what a file that starts with them is), for files torch cannot read
_MAGIC: tuple[tuple[bytes, str], ...] = (
    (b"\x89HDF", "an HDF5 file"), (b"\x93NUMPY", "a NumPy .npy array"), (b"ply", "a PLY point cloud"),
    (b"\x89PNG", "a PNG image"), (b"\xff\xd8\xff", "a JPEG image"), (b"PF\n", "a PFM depth map"),
    (b"Pf\n", "a PFM depth map"), (b"\x1f\x8b", "a gzip archive"),
)


def _text_kind(head: bytes) -> str | None:
    try:
        text = head.decode("utf-8")
    except UnicodeDecodeError:
        return None
    if any(ord(c) < 9 or 13 < ord(c) < 32 for c in text):
        return None
    stripped = text.lstrip()
    if stripped[:1] in "{[":
        try:
            json.loads(stripped)
            return "a JSON file"
        except ValueError:
            if len(head) < 4096:
                return "a text file that looks like broken JSON"
            return "a JSON (or other text) file"
    first = next((line.strip() for line in text.splitlines() if line.strip()), "")
    return f"a text file (first line: {first[:60]!r})"


def file_kind(path: Path) -> str | None:
    """What ``path`` is when it cannot be a PyTorch checkpoint ("an empty file", "a JSON file", "a truncated zip
    archive", ...), or None when it looks like one (a torch zip file or a legacy pickle)."""
    size = path.stat().st_size
    if size == 0:
        return "an empty file (0 bytes)"
    with open(path, "rb") as handle:
        head = handle.read(4096)
    if head.startswith(b"PK\x03\x04"):
        try:
            with zipfile.ZipFile(path) as archive:
                names = archive.namelist()
        except (zipfile.BadZipFile, OSError):
            return f"a truncated or damaged zip archive ({size:,} bytes; a checkpoint cut off while written?)"
        if not any(n.endswith("data.pkl") for n in names):
            return f"a zip archive of {len(names)} files without a PyTorch pickle"
        return None
    if head[:1] == b"\x80":  # a pickle (torch's legacy format starts with one)
        return None
    for magic, kind in _MAGIC:
        if head.startswith(magic):
            return kind
    return _text_kind(head) or f"not a PyTorch checkpoint (it starts with bytes {head[:8].hex(' ')})"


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


def read_checkpoint(path_or_dict: PathOrDict, map_location: Any = "cpu", allow_pickle: bool = False,
                    verify_digest: bool = True) -> dict:
    """A checkpoint as a dict; a mapping is returned as it is, a path loaded with tensors-only unpickling and
    checked against its content digest (:mod:`mvsmamba.checkpoints.digest`; a file without one is read with a
    one-line note).

    allow_pickle: if the tensors-only load refuses the file (a Lightning checkpoint whose hyper-parameters hold
    Hydra partials), unpickle it fully; only for files one trusts (unpickling can run code). Never for official ones.
    A file that is not a checkpoint, or whose content differs from its digest, raises :class:`CheckpointError`
    saying what it is. verify_digest=False: the caller checks it (``inspect`` shows the result).
    """
    from mvsmamba.checkpoints.digest import verify  # here: the digest module imports this one

    if isinstance(path_or_dict, Mapping):
        return dict(path_or_dict)
    path = Path(path_or_dict)
    if not path.is_file():
        raise FileNotFoundError(f"checkpoint {path} does not exist" if not path.is_dir()
                                else f"checkpoint {path} is a folder, not a file")
    kind = file_kind(path)
    if kind is not None:
        raise CheckpointError(f"{path} is not a PyTorch checkpoint: it is {kind}")
    try:
        loaded = torch.load(path, map_location=map_location, weights_only=True)
    except pickle.UnpicklingError as error:
        if not allow_pickle:
            raise CheckpointError(f"{path}: holds objects besides tensors and plain types ({_sniff(path)}); "
                                  f"refused: {str(error).splitlines()[0]}") from None
        log.info("%s holds pickled objects besides tensors; loading it fully", path)
        loaded = _load_fully(path, map_location)
    except Exception as error:  # noqa: BLE001 - torch raises many types for a damaged file; all mean the same
        message = str(error).splitlines()[0] if str(error) else ""
        raise CheckpointError(f"{path}: not a readable PyTorch checkpoint (truncated or damaged?): "
                              f"{type(error).__name__}: {message}") from None
    if not isinstance(loaded, Mapping):
        raise CheckpointError(f"{path}: holds a {type(loaded).__name__}, not a checkpoint dict")
    if verify_digest:
        verify(loaded, path)
    return dict(loaded)


# ----------------------------------------------------------------------------------------------- layouts

def is_state_dict(value: Any) -> bool:
    return isinstance(value, Mapping) and bool(value) and all(isinstance(v, torch.Tensor) for v in value.values())


def strip_prefix(state: Mapping[str, torch.Tensor], prefix: str) -> dict[str, torch.Tensor]:
    """Drop ``prefix`` from the keys when every key has it (DataParallel's ``module.``, Lightning's ``net.``)."""
    if state and all(k.startswith(prefix) for k in state):
        return {k[len(prefix):]: v for k, v in state.items()}
    return dict(state)


def _has(state: Mapping[str, Any], markers: tuple[str, ...]) -> bool:
    return any(k.startswith(markers) for k in state)


#: (kind, what it is, test on the checkpoint dict), first match wins
CHECKPOINT_KINDS: tuple[tuple[str, str, Callable[[Mapping], bool]], ...] = (
    ("official", "the authors' release (a dict with 'model')",
     lambda c: is_state_dict(c.get("model")) and _has(strip_prefix(c["model"], "module."), ("feature.", "reg."))),
    ("model-other", "a dict whose 'model' holds the state dict of another network (no 'feature.'/'reg.' keys)",
     lambda c: is_state_dict(c.get("model"))),
    ("native", "a Lightning checkpoint of this project ('state_dict' with 'net.' keys)",
     lambda c: is_state_dict(c.get("state_dict")) and all(k.startswith(("net.", "loss.")) for k in c["state_dict"])),
    ("lightning-other", "a Lightning checkpoint of another module ('state_dict' without 'net.' keys)",
     lambda c: is_state_dict(c.get("state_dict"))),
    ("official-state-dict", "a bare state dict of the authors' network",
     lambda c: is_state_dict(c) and _has(strip_prefix(c, "module."), OFFICIAL_MARKERS)),
    ("native-state-dict", "a bare state dict of this project's network",
     lambda c: is_state_dict(c) and _has(strip_prefix(c, "net."), NATIVE_MARKERS)),
    ("state-dict", "a bare state dict of an unknown network", is_state_dict),
)


def checkpoint_kind(checkpoint: Mapping[str, Any]) -> tuple[str, str]:
    """(kind, description) of a checkpoint dict; kind is one of :data:`CHECKPOINT_KINDS` or "unknown"."""
    for kind, description, test in CHECKPOINT_KINDS:
        if test(checkpoint):
            return kind, description
    keys = ", ".join(repr(k) for k in list(checkpoint)[:SHOWN])
    return "unknown", f"not a checkpoint this project knows (top-level keys {keys or 'none'})"


# ----------------------------------------------------------------------------------------------- fitting a network

def _listing(keys: list[str]) -> str:
    shown = ", ".join(keys[:SHOWN])
    return f"{len(keys)} ({shown}{', ...' if len(keys) > SHOWN else ''})"


def _prefix_counts(keys: list[str]) -> str:
    counts = Counter(".".join(k.split(".")[:2]) for k in keys)
    return ", ".join(f"{p}.* x{n}" for p, n in counts.most_common(SHOWN))


def aggregation_parts(keys) -> list[str]:
    """The aggregation modules a state dict's keys hold: ['dm.0', 'sdm'], [] for the plain FPN."""
    parts = set()
    for key in keys:
        if key.startswith("feature.aggregation."):
            name = key[len("feature.aggregation."):].split(".")
            parts.add(f"{name[0]}.{name[1]}" if name[0] == "dm" and len(name) > 1 else name[0])
    return sorted(parts)


def _architecture_guess(state: Mapping[str, Any], expected: Mapping[str, Any], looks_like: str) -> str:
    theirs, ours = aggregation_parts(state), aggregation_parts(expected)
    if theirs == ours:
        return f"{looks_like}, of the same aggregation modules ({', '.join(ours) or 'none'}) in another configuration"
    held = f"aggregation modules {', '.join(theirs)}" if theirs else "no aggregation modules (aggregation=none)"
    wanted = ", ".join(ours) or "none"
    return f"{looks_like} with {held}, where the configured network has {wanted}: a different variant"


def check_fits(net: nn.Module, state: Mapping[str, torch.Tensor], unmapped: list[str], origin: str,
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
    raise CheckpointError(f"{origin} does not fit {target}: " + "; ".join(problems)
                          + f". It looks like {_architecture_guess(state, expected, looks_like)}.")
