"""Lightning's checkpoint writer, made atomic: ``trainer.plugins`` in conf/trainer/default.yaml."""
from __future__ import annotations

import errno
import os
import shutil
from pathlib import Path
from typing import Any

import torch
from lightning.pytorch.plugins.io import TorchCheckpointIO

from mvsmamba.checkpoints.digest import stamp
from mvsmamba.utils.atomic import atomic_path


class AtomicCheckpointIO(TorchCheckpointIO):
    """Writes every checkpoint to a temporary file, fsyncs and renames it: a killed run keeps the previous one.
    Every checkpoint carries its content digest (:func:`mvsmamba.checkpoints.digest.stamp`), checked wherever it is
    read: a file damaged later is refused.

    A write that fails (torch reports it as ``enforce fail at inline_container.cc``) is an OSError naming the file:
    ENOSPC ("No space left on device") when the folder has less room left than the checkpoint needed.
    """

    def save_checkpoint(self, checkpoint: dict[str, Any], path: str | os.PathLike,
                        storage_options: Any | None = None) -> None:
        if storage_options is not None:
            raise TypeError(f"{type(self).__name__} takes no storage_options, got {storage_options!r}")
        stamped = stamp(checkpoint)
        with atomic_path(path) as tmp:
            try:
                torch.save(stamped, tmp)
            except RuntimeError as error:
                raise _write_error(Path(path), tmp, error) from None


def _write_error(path: Path, tmp: Path, error: RuntimeError) -> OSError:
    # what was written before the failure: a folder with less than that left is full
    written = tmp.stat().st_size if tmp.exists() else 0
    free = shutil.disk_usage(path.parent).free
    if free <= max(written, 1 << 20):
        return OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(path))
    return OSError(errno.EIO, f"writing the checkpoint failed ({str(error).splitlines()[0]})", str(path))
