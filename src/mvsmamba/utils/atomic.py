"""Files that are either complete or absent: write to a temporary file beside the target, fsync, rename.

A run killed while writing (SIGKILL, a full disk, a pre-empted node) leaves the previous version or nothing, never
a truncated checkpoint, PFM or PLY that looks complete.
"""
from __future__ import annotations

import os
from contextlib import contextmanager
from pathlib import Path
from typing import Iterator


@contextmanager
def atomic_path(path: str | os.PathLike) -> Iterator[Path]:
    """Yields a temporary path beside ``path``; when the block succeeds, its contents are fsynced and renamed to
    ``path`` (atomic on POSIX file systems); when it fails, the temporary file is removed and ``path`` untouched,
    and an OSError that names no file (a write into a full disk) is raised naming ``path``."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    # same folder (rename stays atomic), same suffix (writers that pick the format by extension still work)
    tmp = path.with_name(f".{path.stem}.partial-{os.getpid()}{path.suffix}")
    try:
        yield tmp
        with open(tmp, "rb") as written:
            os.fsync(written.fileno())
        os.replace(tmp, path)
    except OSError as error:
        if error.filename is not None:
            raise
        # a write into an open file (a full disk: ENOSPC) names no file: name the one being written
        raise OSError(error.errno, error.strerror or str(error), str(path)) from error
    finally:
        tmp.unlink(missing_ok=True)
    try:  # the rename itself survives a power loss only once the folder is synced
        folder = os.open(path.parent, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(folder)
    except OSError:
        pass
    finally:
        os.close(folder)
