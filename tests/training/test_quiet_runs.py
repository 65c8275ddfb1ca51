"""A run says what is about the run, and counts epochs one way: no "Total FLOPs: 0", no Lightning tips (with
extras.ignore_warnings=false too), no weights_only notice when a stop signal saves last.ckpt; epoch 1 is the first
in the log lines, the checkpoint names and the progress bar; a full disk during an evaluation names the file."""
import errno
import logging
import os
import signal

import hydra
import pytest
from lightning.pytorch.callbacks import Callback
from lightning.pytorch.demos.boring_classes import BoringModel
from lightning.pytorch.utilities.exceptions import SIGTERMException
from omegaconf import open_dict

from mvsmamba.training import extras
from mvsmamba.training.callbacks import ProgressLog

NOISE = ("Total FLOPs", "💡 Tip", "litlogger", "litmodels", "weights_only")


def task_config(cfg):
    """The config without its hydra node, as Hydra hands it to the task."""
    with open_dict(cfg):
        del cfg["hydra"]
    return cfg


class StopAt(Callback):
    """SIGTERM to this process after optimizer step ``step``, as SLURM or `kill` sends it."""

    def __init__(self, step: int):
        self.step = step

    def on_train_batch_end(self, trainer, *args) -> None:
        if trainer.global_step == self.step:
            os.kill(os.getpid(), signal.SIGTERM)


def test_a_stopped_run_is_quiet_and_counts_epochs_from_one(compose_config, tmp_path, caplog, capsys):
    cfg = task_config(compose_config("train", ["extras.ignore_warnings=false", "extras.print_config=false",
                                               "callbacks.model_checkpoint.monitor=null"]))
    extras.apply(cfg)
    callbacks = [hydra.utils.instantiate(cfg.callbacks[name])
                 for name in ("model_checkpoint", "last_checkpoint", "preemption", "rich_progress_bar")]
    trainer = hydra.utils.instantiate(cfg.trainer, callbacks=[*callbacks, ProgressLog(every_n_steps=1, always=True),
                                                              StopAt(step=3)],
                                      logger=False, max_epochs=2, limit_train_batches=2, limit_val_batches=1)
    caplog.set_level(logging.INFO)
    with pytest.raises(SIGTERMException):
        trainer.fit(BoringModel())
    said = caplog.text + "".join(capsys.readouterr())
    assert [noise for noise in NOISE if noise in said] == []
    assert "epoch 1/2 step 2/4: epoch done" in said and "epoch 2/2 step 3/4 lr " in said
    assert "stopped by SIGTERM in epoch 2, at step 3" in said
    assert sorted(p.name for p in (tmp_path / "out" / "checkpoints").iterdir()) == ["epoch_001.ckpt", "last.ckpt"]
    assert callbacks[-1]._get_train_description(trainer.current_epoch).strip() == "Epoch 2/2"


def test_a_full_disk_during_an_evaluation_is_one_line_naming_the_file(compose_config, monkeypatch):
    from mvsmamba.data import predictions  # the prediction folder's writer
    from mvsmamba.training.errors import run
    from mvsmamba.training.evaluate import evaluate
    from mvsmamba.utils.atomic import atomic_path

    def write_into_a_full_disk(path, *args, **kwargs):
        with atomic_path(path):  # the write into the open file fails, as a full disk's does: no file name
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(predictions, "write_pfm", write_into_a_full_disk)
    cfg = task_config(compose_config("eval", ["debug=tiny", "ckpt_path=null", "eval.fuse=false", "cpu_threads=1",
                                              "extras.print_config=false"]))
    with pytest.raises(SystemExit) as stop:
        run(evaluate, cfg)
    first = cfg.paths.output_dir + "/predictions/scan2/depth_est/00000000.pfm"
    assert stop.value.code == (f"error: No space left on device: {first} (free some space there, or write "
                               "elsewhere (paths.log_dir=..., eval.output_dir=...))")


@pytest.mark.parametrize("epochs,threads,says", [(1, 1, "for 1 epoch, tested (test) with 5 views; "),
                                                 (3, 2, "for 3 epochs, tested (test) with 5 views; ")])
def test_a_reports_caption_counts_in_the_singular_where_it_is_one(epochs, threads, says):
    from mvsmamba.tools.report import TABLES, caption

    run = {"choices": {"data": "synthetic"}, "input": {"n_views": 5, "height": 64, "width": 64}, "seed": 0,
           "run": {"epochs": epochs, "eval_n_views": 5}, "cpu_threads": threads, "info": {"devices": "AMD EPYC"}}
    text, _ = caption("components", TABLES["components"], [run], "test")
    assert says in text and "with 5 views for" in text
    assert text.split("AMD EPYC, ")[1].startswith("1 CPU thread." if threads == 1 else "2 CPU threads.")
