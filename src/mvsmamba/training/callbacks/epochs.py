"""Epochs are counted from 1 in every message and file name: epoch 1 is the first, ``epoch_001.ckpt`` is the
checkpoint saved at its end, the progress bar shows ``Epoch 1/3`` during it. Lightning counts from 0
(``trainer.current_epoch``, its ``{epoch}`` in file names, its bar's ``Epoch 0/2``); these callbacks count as the
log lines and ``results.json`` do."""
from __future__ import annotations

from typing import Any

import lightning as L
from lightning.pytorch.callbacks import ModelCheckpoint, RichProgressBar


def epoch_number(trainer: L.Trainer) -> int:
    """The epoch in progress, or just finished at its end, counted from 1."""
    return trainer.current_epoch + 1


def of_epochs(number: int, max_epochs: int | None) -> str:
    """'2/15' for the second of 15 epochs; '2' where the run has no number of epochs (max_epochs -1 or None: it
    ends by trainer.max_steps or max_time)."""
    return f"{number}/{max_epochs}" if max_epochs is not None and max_epochs > 0 else str(number)


class EpochCheckpoint(ModelCheckpoint):
    """A ModelCheckpoint whose ``{epoch}`` in ``filename`` counts from 1: ``epoch_003.ckpt`` after the third."""

    def format_checkpoint_name(self, metrics: dict[str, Any], filename: str | None = None, ver: int | None = None,
                               prefix: str | None = None) -> str:
        if "epoch" in metrics:
            metrics = {**metrics, "epoch": metrics["epoch"] + 1}
        return super().format_checkpoint_name(metrics, filename=filename, ver=ver, prefix=prefix)


class EpochProgressBar(RichProgressBar):
    """Lightning's Rich bar with ``Epoch 1/3`` for the first of three epochs (its own says ``Epoch 0/2``)."""

    def _get_train_description(self, current_epoch: int) -> str:
        description = f"Epoch {of_epochs(current_epoch + 1, self.trainer.max_epochs)}"
        return f"{description:{len(self.validation_description)}}"  # as wide as the validation bar's: no flicker
