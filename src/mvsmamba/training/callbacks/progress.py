"""Progress as log lines, for runs whose output is not a terminal (SLURM, nohup, CI), where the Rich bar draws
nothing: one line every ``every_n_steps`` training steps and one at each epoch's end, in the run's ``train.log``
too."""
from __future__ import annotations

import logging
import sys
import time

import lightning as L
from lightning.pytorch.callbacks import Callback

from mvsmamba.training.callbacks.epochs import epoch_number, of_epochs

log = logging.getLogger(__name__)


def _duration(seconds: float) -> str:
    seconds = int(round(max(seconds, 0.0)))
    hours, rest = divmod(seconds, 3600)
    minutes, seconds = divmod(rest, 60)
    return f"{hours}h{minutes:02d}m{seconds:02d}s" if hours else f"{minutes}m{seconds:02d}s"


def _number(value) -> str:
    value = float(value)
    return f"{value:.3g}" if abs(value) < 1e-2 or abs(value) >= 1e4 else f"{value:.4g}"


def _unit(name: str) -> str:
    metric = name.rsplit("/", 1)[-1]
    return " mm" if metric in ("mae", "rmse") else " %" if metric.startswith("prec_") or metric == "rel_mae" else ""


class ProgressLog(Callback):
    """``epoch 2/15 step 1200/9000 loss 1.234 lr 1e-03 0.81 s/step ETA 1h45m`` every ``every_n_steps`` steps, and
    at each epoch's end the epoch's time and its validation metrics. Quiet on a terminal (the progress bar shows it)
    unless ``always``; rank 0 only."""

    def __init__(self, every_n_steps: int = 50, always: bool = False):
        if every_n_steps < 1:
            raise ValueError(f"every_n_steps must be >= 1, got {every_n_steps}")
        self.every_n_steps, self.always = int(every_n_steps), bool(always)
        self._start = self._epoch_start = 0.0
        self._last_step = self._first_step = 0

    def active(self, trainer: L.Trainer) -> bool:
        return trainer.is_global_zero and (self.always or not sys.stdout.isatty())

    def _eta(self, trainer: L.Trainer) -> tuple[float, float]:
        """(seconds per step since the start, seconds left)."""
        steps = max(trainer.global_step - self._first_step, 1)
        per_step = (time.monotonic() - self._start) / steps
        total = trainer.estimated_stepping_batches
        left = (total - trainer.global_step) * per_step if total and total != float("inf") else 0.0
        return per_step, left

    def on_train_start(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        self._start = self._epoch_start = time.monotonic()
        self._first_step = trainer.global_step  # a resumed run counts from where it resumed

    def on_train_epoch_start(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        self._epoch_start = time.monotonic()

    def _where(self, trainer: L.Trainer) -> str:
        total = trainer.estimated_stepping_batches
        steps = f"{trainer.global_step}/{int(total)}" if total and total != float("inf") else str(trainer.global_step)
        return f"epoch {of_epochs(epoch_number(trainer), trainer.max_epochs)} step {steps}"

    def on_train_batch_end(self, trainer: L.Trainer, pl_module: L.LightningModule, outputs, batch, batch_idx) -> None:
        step = trainer.global_step
        if not self.active(trainer) or step == self._last_step or step % self.every_n_steps:
            return
        self._last_step = step
        metrics = trainer.callback_metrics
        parts = [self._where(trainer)]
        if "train/loss" in metrics:
            parts.append(f"loss {_number(metrics['train/loss'])}")
        if trainer.optimizers:
            parts.append(f"lr {trainer.optimizers[0].param_groups[0]['lr']:.2g}")
        per_step, left = self._eta(trainer)
        parts.append(f"{per_step:.2f} s/step ETA {_duration(left)}")
        log.info(" ".join(parts))

    def on_train_epoch_end(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        if not self.active(trainer):
            return
        metrics = trainer.callback_metrics
        shown = [f"{k} {_number(v)}{_unit(k)}" for k, v in sorted(metrics.items())
                 if k.startswith("val/") and "loss_stage" not in k] or ["no validation"]
        per_step, left = self._eta(trainer)
        log.info("%s: epoch done in %s; %s; ETA %s", self._where(trainer),
                 _duration(time.monotonic() - self._epoch_start), ", ".join(shown), _duration(left))
