"""Lightning's checkpoint writer, made atomic: ``trainer.plugins`` in conf/trainer/default.yaml."""
from __future__ import annotations

import os
from typing import Any

import torch
from lightning.pytorch.plugins.io import TorchCheckpointIO

from mvsmamba.utils.atomic import atomic_path


class AtomicCheckpointIO(TorchCheckpointIO):
    """Writes every checkpoint to a temporary file, fsyncs and renames it: a killed run keeps the previous one."""

    def save_checkpoint(self, checkpoint: dict[str, Any], path: str | os.PathLike,
                        storage_options: Any | None = None) -> None:
        if storage_options is not None:
            raise TypeError(f"{type(self).__name__} takes no storage_options, got {storage_options!r}")
        with atomic_path(path) as tmp:
            torch.save(checkpoint, tmp)
