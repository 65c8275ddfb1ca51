"""The content digest every checkpoint this project writes carries, and its check when a checkpoint is read.

The digest is a SHA-256 over the checkpoint's content as loaded (every tensor's dtype, shape and bytes; every plain
value; dict keys in sorted order), the digest entry itself left out. It lives inside the checkpoint, in its record
(``checkpoint["mvsmamba"]["content_digest"]``), so it survives copying and renaming, and a file written atomically
carries it from the first byte (there is no second file to fall behind). Bytes zeroed or overwritten anywhere in the
file change a tensor or a value, or leave the file unreadable: either way the file is refused, named in one line.
"""
from __future__ import annotations

import enum
import hashlib
import logging
import os
import time
from pathlib import Path
from typing import Any, Mapping

import numpy
import torch
from omegaconf import OmegaConf

from mvsmamba.checkpoints.files import CheckpointError
from mvsmamba.checkpoints.records import RECORD_KEY

log = logging.getLogger(__name__)

#: the record's entry that holds the digest: {"sha256": hex, "written": "2026-12-20 11:30:05 UTC"}
DIGEST_KEY = "content_digest"
#: hex digits a message shows of a digest
SHOWN = 16


def _token(hasher: Any, tag: bytes, payload: bytes | memoryview) -> None:
    # tag and length before every payload: no two different contents feed the hasher the same bytes
    hasher.update(tag + len(payload).to_bytes(8, "little"))
    hasher.update(payload)


def _qualified_name(kind: type) -> str:
    return f"{kind.__module__}.{kind.__qualname__}"


def _scalar(value: Any) -> str | None:
    """The canonical text of a plain value (subclasses of int, float, str written as the base type), or None."""
    if value is None or isinstance(value, bool):
        return repr(value)
    if isinstance(value, int):
        return f"int:{int.__repr__(value)}"
    if isinstance(value, float):
        return f"float:{float.__repr__(value)}"
    if isinstance(value, complex):
        return f"complex:{complex.__repr__(value)}"
    if isinstance(value, str):
        return f"str:{str.__str__(value)}"
    return None


def tensor_bytes(tensor: torch.Tensor) -> memoryview | bytes:
    """A tensor's values as bytes in row-major order (dense, on the CPU, conjugation and negation resolved): what
    both digests below read of every tensor."""
    tensor = tensor.detach()
    if tensor.layout != torch.strided:
        tensor = tensor.to_dense()
    flat = tensor.cpu().resolve_conj().resolve_neg().contiguous().reshape(-1)
    return memoryview(flat.view(torch.uint8).numpy()) if flat.numel() else b""


def weights_digest(state_dict: Mapping[str, torch.Tensor]) -> str:
    """SHA-256 (16 hex digits) of a state dict's names, dtypes and bytes, names in sorted order: the same weights
    give the same digest, whatever file or format they came from (what identifies an evaluation's producer, unlike
    :func:`content_sha256`, which identifies a whole checkpoint)."""
    hasher = hashlib.sha256()
    for name, tensor in sorted(state_dict.items()):
        hasher.update(name.encode())
        hasher.update(str(tensor.dtype).encode())
        hasher.update(tensor_bytes(tensor))
    return hasher.hexdigest()[:16]


def _feed_tensor(hasher: Any, tensor: torch.Tensor) -> None:
    _token(hasher, b"T", f"{tensor.dtype}{tuple(tensor.shape)}".encode())
    _token(hasher, b"B", tensor_bytes(tensor))


def _feed(hasher: Any, value: Any) -> None:
    """Feed ``value`` to ``hasher`` canonically: the same content gives the same bytes before saving and after
    loading. Objects other than tensors, arrays, containers and plain values count by their type alone."""
    if OmegaConf.is_config(value):
        value = OmegaConf.to_container(value, resolve=False)
    if isinstance(value, torch.Tensor):
        _feed_tensor(hasher, value)
    elif isinstance(value, enum.Enum):
        _token(hasher, b"E", f"{_qualified_name(type(value))}.{value.name}".encode())
    elif (text := _scalar(value)) is not None:
        _token(hasher, b"S", text.encode())
    elif isinstance(value, (bytes, bytearray)):
        _token(hasher, b"b", bytes(value))
    elif isinstance(value, Mapping):
        items = sorted(value.items(), key=lambda item: (type(item[0]).__name__, repr(item[0])))
        _token(hasher, b"D", str(len(items)).encode())
        for key, item in items:
            _feed(hasher, key)
            _feed(hasher, item)
    elif isinstance(value, (list, tuple)):
        _token(hasher, b"L" if isinstance(value, list) else b"U", str(len(value)).encode())
        for item in value:
            _feed(hasher, item)
    elif isinstance(value, (set, frozenset)):
        parts = sorted(content_sha256(item) for item in value)
        _token(hasher, b"Z", "".join(parts).encode())
    elif isinstance(value, os.PathLike):
        _token(hasher, b"P", os.fspath(value).encode())
    elif isinstance(value, (numpy.ndarray, numpy.generic)) and not numpy.asarray(value).dtype.hasobject:
        array = numpy.ascontiguousarray(value)
        _token(hasher, b"N", f"{array.dtype.str}{array.shape}".encode())
        _token(hasher, b"B", memoryview(array.reshape(-1).view(numpy.uint8)))
    else:
        _token(hasher, b"O", _qualified_name(type(value)).encode())


def content_sha256(value: Any) -> str:
    """SHA-256 (hex) of ``value``'s content (see :func:`_feed`)."""
    hasher = hashlib.sha256()
    _feed(hasher, value)
    return hasher.hexdigest()


def _without_digest(checkpoint: Mapping[str, Any]) -> dict[str, Any]:
    content = dict(checkpoint)
    record = content.get(RECORD_KEY)
    if isinstance(record, Mapping) and DIGEST_KEY in record:
        content[RECORD_KEY] = {k: v for k, v in record.items() if k != DIGEST_KEY}
    return content


def stamp(checkpoint: Mapping[str, Any]) -> dict[str, Any]:
    """``checkpoint`` with its content digest in its record (a record is added where there is none; an older
    digest, e.g. of the checkpoint a slimmed copy came from, is replaced). The argument is not changed."""
    content = _without_digest(checkpoint)
    entry = {"sha256": content_sha256(content),
             "written": time.strftime("%Y-%m-%d %H:%M:%S UTC", time.gmtime())}
    record = content.get(RECORD_KEY)
    return {**content, RECORD_KEY: {**(record if isinstance(record, Mapping) else {}), DIGEST_KEY: entry}}


#: files whose bytes were checked another way (the shipped checkpoint against its sidecar's SHA-256):
#: (resolved path, size, mtime) -> how, so that a file changed since is not vouched for
_VOUCHED: dict[tuple[str, int, int], str] = {}


def _file_key(path: Path) -> tuple[str, int, int]:
    status = path.stat()
    return str(path.resolve()), status.st_size, status.st_mtime_ns


def vouch_for(path: str | Path, how: str) -> None:
    """Record that ``path``'s bytes were checked by ``how`` ("the SHA-256 its sidecar records"): reading it says so
    instead of noting that it has no content digest."""
    _VOUCHED[_file_key(Path(path))] = how


def verify(checkpoint: Mapping[str, Any], path: str | Path) -> str:
    """Check a checkpoint read from ``path`` against its content digest: a one-line :class:`CheckpointError` naming
    the file when they differ; a one-line note where it has none. Returns the status, for ``inspect``."""
    record = checkpoint.get(RECORD_KEY)
    entry = record.get(DIGEST_KEY) if isinstance(record, Mapping) else None
    if not isinstance(entry, Mapping) or not isinstance(entry.get("sha256"), str):
        vouched = _VOUCHED.get(_file_key(Path(path))) if Path(path).is_file() else None
        if vouched:
            return f"none in the file; its bytes match {vouched}"
        log.info("%s has no content digest (written before digests, or elsewhere); not verified", path)
        return "none (written before digests, or elsewhere); not verified"
    expected, found = entry["sha256"], content_sha256(_without_digest(checkpoint))
    if found != expected:
        raise CheckpointError(f"checkpoint {path} is damaged: its content digest does not match (written "
                              f"{entry.get('written', 'at an unknown time')}, expected {expected[:SHOWN]}, found "
                              f"{found[:SHOWN]}); use another copy, or an earlier checkpoint of the run")
    return f"sha256 {expected[:SHOWN]}..., verified (written {entry.get('written', 'at an unknown time')})"
