"""Inter-process locks on folders: shared while a folder is read, exclusive while it is written (POSIX flock on a
``.<name>.lock`` file beside the folder; no locking where fcntl does not exist)."""
from __future__ import annotations

from contextlib import contextmanager
from pathlib import Path
from typing import IO, Iterator

try:
    import fcntl
except ImportError:  # Windows
    fcntl = None

__all__ = ["FolderBusyError", "acquire", "folder_lock"]


class FolderBusyError(RuntimeError):
    """Another process holds the folder's lock and waiting was not asked for."""


def lock_file(folder: str | Path) -> Path:
    folder = Path(folder)
    return folder.parent / f".{folder.name}.lock"


def acquire(folder: str | Path, shared: bool, wait: bool = True) -> IO:
    """Lock ``folder``; the lock lasts until the returned handle is closed. ``wait=False`` raises
    :class:`FolderBusyError` instead of waiting for a holder of a conflicting lock."""
    path = lock_file(folder)
    path.parent.mkdir(parents=True, exist_ok=True)
    handle = open(path, "a")
    if fcntl is not None:
        mode = (fcntl.LOCK_SH if shared else fcntl.LOCK_EX) | (0 if wait else fcntl.LOCK_NB)
        try:
            fcntl.flock(handle, mode)
        except BlockingIOError:
            handle.close()
            raise FolderBusyError(f"{folder} is in use by another process (lock {path})") from None
    return handle


@contextmanager
def folder_lock(folder: str | Path, shared: bool = False, wait: bool = True) -> Iterator[None]:
    """``with folder_lock(folder):`` holds the lock (see :func:`acquire`) for the block."""
    handle = acquire(folder, shared, wait)
    try:
        yield
    finally:
        handle.close()
