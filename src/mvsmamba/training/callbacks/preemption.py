"""Save a checkpoint and stop when the job is told to go: SIGTERM, SIGUSR1 as SLURM sends it before pre-emption
(``#SBATCH --signal=USR1@90``), or Ctrl-C (SIGINT; a second Ctrl-C stops at once, without a checkpoint)."""
from __future__ import annotations

import logging
import signal
from pathlib import Path

import lightning as L
from lightning.pytorch.callbacks import Callback, ModelCheckpoint
from lightning.pytorch.trainer.states import TrainerFn
from lightning.pytorch.utilities.exceptions import SIGTERMException

from mvsmamba.training.callbacks.epochs import epoch_number

log = logging.getLogger(__name__)

#: the name of the signal that stopped the last training run of this process ("SIGTERM", "SIGUSR1", "SIGINT")
_stopped_by: list[str] = []


def stop_signal() -> str | None:
    """Which signal asked the last stopped training of this process to stop, or None."""
    return _stopped_by[-1] if _stopped_by else None


class PreemptionCheckpoint(Callback):
    """On SIGTERM (Lightning stops at the next batch boundary) save ``last.ckpt`` in the ModelCheckpoint's folder
    before the process exits, so ``ckpt_path=last`` continues the run exactly where it stopped.

    SIGUSR1 is turned into the same stop unless something else (Lightning's SLURM auto-requeue) already handles it;
    so is the first Ctrl-C (SIGINT) of a training run in the main thread. ``saved``: the checkpoint written on the
    last stop, or None.
    """

    def __init__(self, filename: str = "last.ckpt"):
        self.filename = filename
        self.saved: Path | None = None
        self._previous: dict[int, object] = {}

    @staticmethod
    def _to_sigterm(signum, frame) -> None:
        name = signal.Signals(signum).name
        if name == "SIGINT":
            log.warning("Ctrl-C: saving checkpoints/last.ckpt at the next batch boundary, then stopping "
                        "(press Ctrl-C again to stop at once, without it)")
            signal.signal(signal.SIGINT, signal.default_int_handler)
        _stopped_by.append(name)
        signal.raise_signal(signal.SIGTERM)

    def _take(self, signum: int) -> None:
        self._previous[signum] = signal.signal(signum, self._to_sigterm)

    def on_train_start(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        _stopped_by.clear()
        # after Lightning registered its own handlers (Trainer._run), so an auto-requeue handler is left in place
        if hasattr(signal, "SIGUSR1") and signal.getsignal(signal.SIGUSR1) in (signal.SIG_DFL, None):
            self._take(signal.SIGUSR1)
        if signal.getsignal(signal.SIGINT) is signal.default_int_handler:
            try:
                self._take(signal.SIGINT)
            except ValueError:  # not the main thread: Ctrl-C keeps its KeyboardInterrupt
                pass

    def teardown(self, trainer: L.Trainer, pl_module: L.LightningModule, stage: str) -> None:
        for signum, previous in self._previous.items():
            signal.signal(signum, previous)
        self._previous = {}

    def _checkpoint_path(self, trainer: L.Trainer) -> Path:
        checkpoint = next((c for c in trainer.callbacks if isinstance(c, ModelCheckpoint) and c.dirpath), None)
        folder = Path(checkpoint.dirpath) if checkpoint is not None else Path(trainer.default_root_dir) / "checkpoints"
        return folder / self.filename

    def on_exception(self, trainer: L.Trainer, pl_module: L.LightningModule, exception: BaseException) -> None:
        if not isinstance(exception, SIGTERMException) or trainer.state.fn != TrainerFn.FITTING:
            return
        path = self._checkpoint_path(trainer)
        # every rank takes part; rank 0 writes. The whole training state (weights_only=False), said so: Lightning
        # would otherwise tell that it chose it
        trainer.save_checkpoint(path, weights_only=False)
        self.saved = path
        log.warning("stopped by %s in epoch %d, at step %d: saved %s (resume with ckpt_path=last)",
                    stop_signal() or "SIGTERM", epoch_number(trainer), trainer.global_step, path)
