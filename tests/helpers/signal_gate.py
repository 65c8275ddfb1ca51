"""Test-only callbacks that park a run at a known batch until a signal or a kill arrives, so that the resume tests
send SIGTERM/SIGUSR1/SIGINT/SIGKILL from outside at a deterministic step instead of racing the trainer."""
from __future__ import annotations

import time
from pathlib import Path

import lightning as L
from lightning.pytorch.callbacks import Callback


class WaitForSignalAt(Callback):
    """After optimizer step ``step`` write ``marker`` and wait (at most ``timeout`` s) until Lightning has seen a stop
    signal; a SIGKILL simply ends the wait with the process."""

    def __init__(self, step: int, marker: str, timeout: float = 120.0):
        self.step, self.marker, self.timeout = step, Path(marker), timeout

    def on_train_batch_end(self, trainer: L.Trainer, *args) -> None:
        if trainer.global_step != self.step:
            return
        self.marker.write_text(str(self.step))
        deadline = time.monotonic() + self.timeout
        while not trainer.received_sigterm and time.monotonic() < deadline:
            time.sleep(0.01)


class ParkAfterTestBatch(Callback):
    """After test batch ``batch`` write ``marker`` and wait (at most ``timeout`` s) to be killed: an evaluation
    interrupted at a chosen view."""

    def __init__(self, batch: int, marker: str, timeout: float = 120.0):
        self.batch, self.marker, self.timeout = batch, Path(marker), timeout

    def on_test_batch_end(self, trainer: L.Trainer, pl_module, outputs, batch, batch_idx, dataloader_idx=0) -> None:
        if batch_idx == self.batch:
            self.marker.write_text(str(batch_idx))
            time.sleep(self.timeout)
