"""Hydra callbacks (``hydra.callbacks`` in conf/hydra/default.yaml): checks that must happen before Hydra itself
creates the run's folder, where an error would otherwise be Hydra's traceback."""
from __future__ import annotations

from pathlib import Path
from typing import Any

from hydra.experimental.callback import Callback
from omegaconf import DictConfig


def _make(folder: Any) -> None:
    from mvsmamba.training.tasks import describe_os_error

    try:
        Path(str(folder)).mkdir(parents=True, exist_ok=True)
    except OSError as error:
        raise SystemExit(f"error: {describe_os_error(error)}") from None


class OutputFolderCheck(Callback):
    """The run's (or the sweep's) output folder can be made: else one line naming it and what to do."""

    def on_run_start(self, config: DictConfig, **kwargs: Any) -> None:
        _make(config.hydra.run.dir)

    def on_multirun_start(self, config: DictConfig, **kwargs: Any) -> None:
        _make(config.hydra.sweep.dir)
