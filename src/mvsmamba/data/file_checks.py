"""Every file a run will read, checked before the first step: images and masks by their headers (PNG chunks, JPEG
markers: size, decodable dimensions, a complete file), depth maps read whole (PFM header, one channel, finite
values), camera files parsed. Each reader says which files a sample reads (``sample_files(i)``, a list of
:class:`NeededFile`).

The verdicts are cached per file, keyed by (path relative to the data folder, size, mtime_ns) and
:data:`CHECKS_VERSION`, in ``<data root>/.mvsmamba_file_checks.json`` (or, where the data folder is read-only,
under ``$XDG_CACHE_HOME/mvsmamba/file_checks/``): a second run over an unchanged folder reads no file, and a
changed file is checked again.
"""
from __future__ import annotations

import hashlib
import json
import logging
import os
import struct
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Callable, Iterable, NamedTuple

from mvsmamba.data.io import MVSDataError, read_cam_file, read_depth_map, read_image
from mvsmamba.utils.atomic import atomic_path
from mvsmamba.utils.progress import LoopProgress

log = logging.getLogger(__name__)

#: bump when a check changes what it accepts: every cached verdict is then redone
CHECKS_VERSION = 1
CACHE_NAME = ".mvsmamba_file_checks.json"
#: files to check (not cached) above which progress is shown: a bar on a terminal, log lines otherwise
PROGRESS_FROM = 500


class NeededFile(NamedTuple):
    """A file a sample reads: ``kind`` one of :data:`CHECKS`' keys; ``shape`` the (H, W) in pixels the reader
    requires of it, None for any size."""

    path: Path
    kind: str
    shape: tuple[int, int] | None = None


class Verdict(NamedTuple):
    """What the check found: ``shape`` (H, W) of an image or depth map (None for other files), ``problem`` the
    one-line message naming the file, None when the file is good."""

    shape: tuple[int, int] | None
    problem: str | None


# ------------------------------------------------------------------------------------------- images

_PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
_JPEG_SOF = {0xC0, 0xC1, 0xC2, 0xC3, 0xC5, 0xC6, 0xC7, 0xC9, 0xCA, 0xCB, 0xCD, 0xCE, 0xCF}
_JPEG_STANDALONE = {0x01, *range(0xD0, 0xD8)}  # TEM and RST0-7 carry no length


def _png_shape(path: Path, size: int) -> tuple[int, int]:
    """(H, W) of a PNG from its IHDR, after walking the chunk headers to IEND (seeks only, no decoding): a file cut
    short ends inside a chunk."""
    with open(path, "rb") as f:
        if f.read(8) != _PNG_SIGNATURE:
            raise MVSDataError(f"{path}: not a PNG file (bad signature)")
        position, shape = 8, None
        while True:
            header = f.read(8)
            if len(header) < 8:
                raise MVSDataError(f"{path}: PNG truncated ({size} bytes, no IEND chunk)")
            length, kind = struct.unpack(">I4s", header)
            if shape is None:
                if kind != b"IHDR" or length != 13:
                    raise MVSDataError(f"{path}: malformed PNG (the first chunk is {kind!r}, not IHDR)")
                dims = f.read(8)
                if len(dims) < 8:
                    raise MVSDataError(f"{path}: PNG truncated ({size} bytes, inside its IHDR chunk)")
                width, height = struct.unpack(">II", dims)
                shape = (height, width)
            position += 12 + length
            if position > size:
                raise MVSDataError(f"{path}: PNG truncated ({size} bytes, its {kind.decode('latin-1')} chunk "
                                   f"ends at byte {position})")
            if kind == b"IEND":
                return shape
            f.seek(position)


def _jpeg_shape(path: Path, size: int) -> tuple[int, int]:
    """(H, W) of a JPEG from its SOF marker; the end-of-image marker must follow the first scan (a file cut short
    has none). Reads the file, decodes nothing."""
    data = path.read_bytes()
    if data[:2] != b"\xff\xd8":
        raise MVSDataError(f"{path}: not a JPEG file (no start-of-image marker)")
    position, shape = 2, None
    while position + 4 <= len(data):
        if data[position] != 0xFF:
            raise MVSDataError(f"{path}: malformed JPEG (no marker at byte {position})")
        marker = data[position + 1]
        if marker == 0xFF:  # fill byte
            position += 1
            continue
        if marker in _JPEG_STANDALONE:
            position += 2
            continue
        length = struct.unpack(">H", data[position + 2:position + 4])[0]
        if marker in _JPEG_SOF and position + 9 <= len(data):
            height, width = struct.unpack(">HH", data[position + 5:position + 9])
            shape = (height, width)
        if marker == 0xDA:  # start of scan: entropy-coded data follows, up to the end-of-image marker
            if shape is None:
                raise MVSDataError(f"{path}: malformed JPEG (a scan before any frame header)")
            if data.rfind(b"\xff\xd9", position + 2 + length) < 0:
                raise MVSDataError(f"{path}: JPEG truncated ({size} bytes, no end-of-image marker)")
            return shape
        position += 2 + length
    raise MVSDataError(f"{path}: JPEG truncated ({size} bytes, ends before its first scan)")


def _decoded_shape(path: Path, size: int) -> tuple[int, int]:
    return read_image(path).shape[:2]


#: header readers by file signature; any other image is decoded whole
_IMAGE_HEADERS: tuple[tuple[bytes, Callable[[Path, int], tuple[int, int]]], ...] = (
    (_PNG_SIGNATURE[:4], _png_shape), (b"\xff\xd8", _jpeg_shape))


def _image_shape(path: Path, size: int) -> tuple[int, int]:
    if size == 0:
        raise MVSDataError(f"{path}: empty image file (0 bytes)")
    with open(path, "rb") as f:
        start = f.read(8)
    reader = next((read for magic, read in _IMAGE_HEADERS if start.startswith(magic)), _decoded_shape)
    height, width = reader(path, size)
    if height == 0 or width == 0:
        raise MVSDataError(f"{path}: image of size {width}x{height} (WxH)")
    return height, width


def _depth_shape(path: Path, size: int) -> tuple[int, int]:
    return read_depth_map(path).shape[:2]  # read whole: NaN/inf anywhere is what the readers refuse


def _camera(path: Path, size: int) -> None:
    read_cam_file(path)


#: what each kind of file must pass: (path, size in bytes) -> (H, W) or None; raises MVSDataError
CHECKS: dict[str, Callable[[Path, int], tuple[int, int] | None]] = {
    "image": _image_shape, "mask": _image_shape, "depth": _depth_shape, "camera": _camera}


def check_file(path: Path, kind: str, size: int | None = None) -> Verdict:
    """The verdict on one file of ``kind`` (see :data:`CHECKS`)."""
    try:
        if size is None:
            size = path.stat().st_size
        shape = CHECKS[kind](path, size)
    except FileNotFoundError:
        return Verdict(None, f"{path}: {kind} file not found")
    except (MVSDataError, OSError, ValueError) as error:
        return Verdict(None, str(error).splitlines()[0] if str(error) else f"{path}: unreadable {kind} file")
    return Verdict(None if shape is None else (int(shape[0]), int(shape[1])), None)


# -------------------------------------------------------------------------------------------- cache

def cache_path(root: Path) -> Path:
    """Where the verdicts on the files under ``root`` are kept: in ``root`` when it is writable, else in the user's
    cache folder under a name derived from ``root``'s resolved path."""
    root = Path(root)
    if os.access(root, os.W_OK):
        return root / CACHE_NAME
    base = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache")
    digest = hashlib.sha256(str(root.resolve()).encode()).hexdigest()[:16]
    return base / "mvsmamba" / "file_checks" / f"{digest}.json"


def _load_cache(path: Path) -> dict[str, list]:
    try:
        record = json.loads(path.read_text())
    except (OSError, ValueError):
        return {}
    if not isinstance(record, dict) or record.get("version") != CHECKS_VERSION:
        return {}
    files = record.get("files")
    return files if isinstance(files, dict) else {}


def _save_cache(path: Path, files: dict[str, list]) -> None:
    try:
        with atomic_path(path) as tmp:
            tmp.write_text(json.dumps({"version": CHECKS_VERSION, "files": files}, separators=(",", ":")))
    except OSError as error:  # a cache that cannot be written costs the next run a check, nothing more
        log.warning("cannot keep the data-file checks in %s (%s); the next run checks again", path, error)


def _key(prefix: str, path: Path) -> str:
    """``path`` relative to the data folder (``prefix``: its path and a separator), else its resolved path."""
    text = str(path)
    return text[len(prefix):].replace(os.sep, "/") if text.startswith(prefix) else str(path.resolve())


# -------------------------------------------------------------------------------------------- check

def check_files(root: Path, needed: Iterable[NeededFile], workers: int | None = None) -> dict[Path, Verdict]:
    """The verdict on every file in ``needed`` (each file once), from the cache where the file is unchanged, else
    by reading it (in ``workers`` threads: reading is mostly waiting on the disk); the cache is then updated."""
    root = Path(root)
    kinds = {need.path: need.kind for need in needed}
    where = cache_path(root)
    cached = _load_cache(where)
    verdicts: dict[Path, Verdict] = {}
    todo: list[tuple[Path, str, str, int, int]] = []
    prefix = os.path.join(str(root), "")
    for path, kind in kinds.items():
        key = _key(prefix, path)
        try:
            stat = path.stat()
        except OSError:
            verdicts[path] = Verdict(None, f"{path}: {kind} file not found")
            continue
        entry = cached.get(key)
        if entry is not None and entry[:3] == [stat.st_size, stat.st_mtime_ns, kind]:
            verdicts[path] = Verdict(None if entry[3] is None else tuple(entry[3]), entry[4])
        else:
            todo.append((path, key, kind, stat.st_size, stat.st_mtime_ns))
    if not todo:
        return verdicts
    start = time.monotonic()
    progress = LoopProgress(len(todo), "checking data files",
                            lambda done, total, s: f"checked {done}/{total} data files ({s:.0f} s)", log,
                            shown=len(todo) >= PROGRESS_FROM)
    workers = workers or min(8, os.cpu_count() or 1)
    try:
        with ThreadPoolExecutor(max_workers=workers) as pool:
            for (path, key, kind, size, mtime), verdict in zip(
                    todo, pool.map(lambda item: check_file(item[0], item[2], item[3]), todo)):
                verdicts[path] = verdict
                cached[key] = [size, mtime, kind, None if verdict.shape is None else list(verdict.shape),
                               verdict.problem]
                progress.advance()
    finally:
        progress.close()
    _save_cache(where, cached)
    log.info("checked %d data files in %.1f s (%d unchanged since the last check)", len(todo),
             time.monotonic() - start, len(verdicts) - len(todo))
    return verdicts


def problem_of(need: NeededFile, verdict: Verdict) -> str | None:
    """What is wrong with ``need``'s file for its reader: the file's own problem, or a size other than the one the
    reader requires."""
    if verdict.problem is not None:
        return verdict.problem
    if need.shape is not None and verdict.shape is not None and tuple(need.shape) != verdict.shape:
        (height, width), (h, w) = need.shape, verdict.shape
        return f"{need.path}: {need.kind} size {w}x{h} (WxH) differs from the data set's {width}x{height}"
    return None
