"""Save a checkpoint and stop when the job is told to go: SIGTERM, or SIGUSR1 as SLURM sends it before pre-emption
(``#SBATCH --signal=USR1@90``)."""
from __future__ import annotations

import logging
import signal
from pathlib import Path

import lightning as L
from lightning.pytorch.callbacks import Callback, ModelCheckpoint
from lightning.pytorch.trainer.states import TrainerFn
from lightning.pytorch.utilities.exceptions import SIGTERMException

log = logging.getLogger(__name__)


class PreemptionCheckpoint(Callback):
    """On SIGTERM (Lightning stops at the next batch boundary) save ``last.ckpt`` in the ModelCheckpoint's folder
    before the process exits, so ``ckpt_path=last`` continues the run exactly where it stopped.

    SIGUSR1 is turned into the same stop unless something else (Lightning's SLURM auto-requeue) already handles it.
    ``saved``: the checkpoint written on the last stop, or None.
    """

    def __init__(self, filename: str = "last.ckpt"):
        self.filename = filename
        self.saved: Path | None = None
        self._previous_usr1 = None

    @staticmethod
    def _usr1_to_sigterm(signum, frame) -> None:
        signal.raise_signal(signal.SIGTERM)

    def on_train_start(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        # after Lightning registered its own handlers (Trainer._run), so an auto-requeue handler is left in place
        if hasattr(signal, "SIGUSR1") and signal.getsignal(signal.SIGUSR1) in (signal.SIG_DFL, None):
            self._previous_usr1 = signal.signal(signal.SIGUSR1, self._usr1_to_sigterm)

    def teardown(self, trainer: L.Trainer, pl_module: L.LightningModule, stage: str) -> None:
        if self._previous_usr1 is not None:
            signal.signal(signal.SIGUSR1, self._previous_usr1)
            self._previous_usr1 = None

    def _checkpoint_path(self, trainer: L.Trainer) -> Path:
        checkpoint = next((c for c in trainer.callbacks if isinstance(c, ModelCheckpoint) and c.dirpath), None)
        folder = Path(checkpoint.dirpath) if checkpoint is not None else Path(trainer.default_root_dir) / "checkpoints"
        return folder / self.filename

    def on_exception(self, trainer: L.Trainer, pl_module: L.LightningModule, exception: BaseException) -> None:
        if not isinstance(exception, SIGTERMException) or trainer.state.fn != TrainerFn.FITTING:
            return
        path = self._checkpoint_path(trainer)
        trainer.save_checkpoint(path)  # every rank takes part; rank 0 writes
        self.saved = path
        log.warning("stopped by a signal at epoch %d, step %d: saved %s (resume with ckpt_path=last)",
                    trainer.current_epoch, trainer.global_step, path)
