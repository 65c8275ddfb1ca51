"""Experiment loggers (wandb, TensorBoard) that never fail or block a run, and image / point-cloud logging to every
logger that can show them. The one place that imports wandb and TensorBoard.

A :class:`GuardedLogger` wraps a Lightning logger: its first exception (network lost, disk full for wandb's offline
files, ...) is logged once as a warning, and from then on that logger is switched off while the run and the other
loggers go on. :func:`wandb_logger` runs online only with credentials and a reachable server, offline otherwise.
"""
from __future__ import annotations

import logging
import netrc
import os
import socket
from pathlib import Path
from typing import Any, Callable, Iterable, Sequence
from urllib.parse import urlparse

import numpy as np
import torch
from hydra.core.hydra_config import HydraConfig
from lightning.pytorch.loggers import Logger, TensorBoardLogger, WandbLogger
from omegaconf import OmegaConf

from mvsmamba.runs import launch_mode
from mvsmamba.runs.identity import NOT_THE_EXPERIMENT
from mvsmamba.visualization.pointcloud import load_points, subsample_points

log = logging.getLogger(__name__)

WANDB_DEFAULT_URL = "https://api.wandb.ai"
#: seconds to wait for the wandb server before deciding to run offline
REACHABILITY_TIMEOUT_S = 3.0
#: points sent to a 3D viewer at most (a fused DTU scan has millions)
MAX_VIEWER_POINTS = 200_000


class GuardedLogger(Logger):
    """A Lightning logger whose failures are logged once as a warning, then ignored (the logger is switched off).

    Everything else is forwarded: ``guarded.logger`` is the wrapped logger, ``guarded.call(fn)`` runs
    ``fn(logger)`` under the same guard (for the image and point-cloud writers), other attributes are the wrapped
    logger's (methods guarded).
    """

    def __init__(self, logger: Logger):
        super().__init__()
        self.logger = logger
        #: the exception that switched the logger off, or None
        self.failure: Exception | None = None

    def call(self, method: Callable[[Logger], Any], default: Any = None) -> Any:
        if self.failure is not None:
            return default
        try:
            return method(self.logger)
        except Exception as error:  # noqa: BLE001  (any logging failure must leave the run alone)
            self.failure = error
            log.warning("logger %s failed (%s: %s); the run continues without it", type(self.logger).__name__,
                        type(error).__name__, error)
            return default

    @property
    def name(self) -> str | None:
        return self.call(lambda logger: logger.name, default=type(self.logger).__name__)

    @property
    def version(self) -> int | str | None:
        return self.call(lambda logger: logger.version)

    @property
    def save_dir(self) -> str | None:
        return self.call(lambda logger: logger.save_dir)

    @property
    def root_dir(self) -> str | None:
        return self.call(lambda logger: logger.root_dir)

    @property
    def log_dir(self) -> str | None:
        return self.call(lambda logger: logger.log_dir)

    @property
    def group_separator(self) -> str:
        return self.logger.group_separator

    @property
    def experiment(self) -> Any:
        return self.call(lambda logger: logger.experiment)

    def log_metrics(self, metrics: dict[str, float], step: int | None = None) -> None:
        self.call(lambda logger: logger.log_metrics(metrics, step))

    def log_hyperparams(self, params: Any, *args: Any, **kwargs: Any) -> None:
        self.call(lambda logger: logger.log_hyperparams(params, *args, **kwargs))

    def log_graph(self, model: Any, input_array: Any = None) -> None:
        self.call(lambda logger: logger.log_graph(model, input_array))

    def save(self) -> None:
        self.call(lambda logger: logger.save())

    def finalize(self, status: str) -> None:
        self.call(lambda logger: logger.finalize(status))

    def after_save_checkpoint(self, checkpoint_callback: Any) -> None:
        self.call(lambda logger: logger.after_save_checkpoint(checkpoint_callback))

    def __getattr__(self, name: str) -> Any:
        if name.startswith("__") or name in ("logger", "failure"):
            raise AttributeError(name)
        attribute = getattr(self.logger, name)
        if not callable(attribute):
            return attribute
        return lambda *args, **kwargs: self.call(lambda logger: getattr(logger, name)(*args, **kwargs))


def unwrap(logger: Logger) -> Logger:
    return logger.logger if isinstance(logger, GuardedLogger) else logger


def _write(logger: Logger, write: Callable[[Logger], None]) -> bool:
    """Run ``write(inner logger)``, guarded when the logger is; whether it succeeded."""
    if isinstance(logger, GuardedLogger):
        return logger.call(lambda inner: write(inner) or True, default=False)
    write(logger)
    return True


# ----------------------------------------------------------------------------------------------------- wandb


def _wandb_host() -> str:
    return urlparse(os.environ.get("WANDB_BASE_URL", WANDB_DEFAULT_URL)).hostname or "api.wandb.ai"


def wandb_has_credentials() -> bool:
    """An API key in WANDB_API_KEY or in ~/.netrc (where ``wandb login`` writes it) for the configured host."""
    if os.environ.get("WANDB_API_KEY"):
        return True
    try:
        return netrc.netrc().authenticators(_wandb_host()) is not None
    except (OSError, netrc.NetrcParseError):
        return False


def wandb_server_reachable(timeout_s: float = REACHABILITY_TIMEOUT_S) -> bool:
    """Whether a TCP connection to the wandb server opens within ``timeout_s``."""
    url = urlparse(os.environ.get("WANDB_BASE_URL", WANDB_DEFAULT_URL))
    port = url.port or (443 if url.scheme == "https" else 80)
    try:
        with socket.create_connection((url.hostname, port), timeout=timeout_s):
            return True
    except OSError:
        return False


def wandb_mode(requested: str | None = None) -> str:
    """``requested`` or WANDB_MODE when set; else "online" with credentials and a reachable server, "offline" if not."""
    chosen = requested or os.environ.get("WANDB_MODE")
    if chosen:
        return "offline" if chosen == "dryrun" else chosen
    return "online" if wandb_has_credentials() and wandb_server_reachable() else "offline"


#: override keys that say where or how a run goes, not what it is: left out of wandb run names
_NOT_IN_NAMES = ("hydra", "hydra/launcher", "hydra/sweeper", "logger", "tags", "extras", "cpu_threads", "seed")


def experiment_overrides(overrides: Sequence[str]) -> list[str]:
    """The overrides that define the experiment (paths, launcher, loggers, devices, resume... left out), as given."""
    kept = []
    for override in overrides:
        key = override.lstrip("+~").split("=", 1)[0]
        if key in _NOT_IN_NAMES or any(key == skip or key.startswith(skip + ".") for skip in NOT_THE_EXPERIMENT):
            continue
        kept.append(override)
    return kept


def run_labels(task: str) -> dict[str, Any]:
    """wandb's name, group and tags for the current Hydra run of ``task`` (task_name): named by the overrides that
    define the experiment (``default`` for none) and the seed where given; grouped by sweep (the task and the
    sweep's folder, its date and time), a single run by its task; tagged with the task and the aggregation."""
    if not HydraConfig.initialized():
        return {"name": None, "group": task, "tags": [task]}
    hydra_cfg = HydraConfig.get()
    overrides = list(hydra_cfg.overrides.task)
    seed = [o for o in overrides if o.split("=", 1)[0] == "seed"]
    name = " ".join(experiment_overrides(overrides) + seed) or "default"
    group = task
    if launch_mode() == "MULTIRUN":
        group = f"{task}/{Path(str(hydra_cfg.sweep.dir)).name}"
    choices = hydra_cfg.runtime.choices or {}
    tags = [task] + ([f"aggregation={choices['aggregation']}"] if choices.get("aggregation") else [])
    return {"name": name[:128], "group": group, "tags": tags}


def hydra_run_config() -> dict[str, Any]:
    """The current Hydra run's composed config (resolved where it can be), with its overrides and group choices;
    {} outside a Hydra run."""
    if not HydraConfig.initialized():
        return {}
    hydra_cfg = HydraConfig.get()
    output_dir = OmegaConf.select(hydra_cfg, "runtime.output_dir", throw_on_missing=False)
    saved = Path(str(output_dir)) / str(hydra_cfg.output_subdir or ".hydra") / "config.yaml"
    record: dict[str, Any] = {}
    if output_dir is not None and saved.exists():
        config = OmegaConf.load(saved)
        try:
            record = OmegaConf.to_container(config, resolve=True)
        except Exception:  # noqa: BLE001  (an interpolation only the running task can resolve: keep it as text)
            record = OmegaConf.to_container(config, resolve=False)
    record["overrides"] = list(hydra_cfg.overrides.task)
    record["choices"] = {k: v for k, v in hydra_cfg.runtime.choices.items() if not k.startswith("hydra")}
    return record


def wandb_logger(project: str = "mvsmamba", save_dir: str = ".", group: str | None = None, name: str | None = None,
                 job_type: str | None = None, tags: Sequence[str] = (), mode: str | None = None,
                 init_timeout_s: float = 30.0, log_model: bool = False, **init_kwargs: Any) -> GuardedLogger:
    """A guarded :class:`WandbLogger` with the run's config; ``name``, ``group`` and the tags added to ``tags``
    default to :func:`run_labels` of the task ``job_type``.

    mode: "online", "offline" or "disabled"; None chooses (see :func:`wandb_mode`). Offline runs are written under
    ``save_dir/wandb`` for a later ``wandb sync``.
    """
    import wandb  # optional dependency (the wandb extra)

    if wandb.run is not None:
        # the previous job of a sequential multirun in this process: without this its run would be reused
        wandb.finish()
    Path(save_dir).mkdir(parents=True, exist_ok=True)
    chosen = mode or os.environ.get("WANDB_MODE")
    mode = wandb_mode(mode)
    labels = run_labels(job_type or "run")
    settings = wandb.Settings(init_timeout=init_timeout_s, silent=True)
    logger = WandbLogger(project=project, save_dir=save_dir, group=group or labels["group"],
                         name=name or labels["name"], job_type=job_type,
                         tags=list(dict.fromkeys([*tags, *labels["tags"]])), mode=mode, config=hydra_run_config(),
                         settings=settings, log_model=log_model, **init_kwargs)
    # Lightning passes wandb's deprecated "anonymous" setting (None), which makes wandb warn on every run
    logger._wandb_init.pop("anonymous", None)
    if mode == "offline":
        why = "WANDB_MODE=offline" if chosen else "no credentials or no server"
        log.info("wandb runs offline (%s); later: wandb sync %s/wandb/offline-run-*", why, save_dir)
    return GuardedLogger(logger)


def tensorboard_logger(save_dir: str, name: str = "tensorboard", **kwargs: Any) -> GuardedLogger:
    """A guarded :class:`TensorBoardLogger` (needs the ``tensorboard`` package): ``tensorboard --logdir save_dir``."""
    return GuardedLogger(TensorBoardLogger(save_dir=save_dir, name=name, default_hp_metric=False, **kwargs))


# ---------------------------------------------------------------------------------- images and point clouds


def _wandb_images(logger: WandbLogger, key: str, images: list[np.ndarray], captions: list[str], step: int) -> None:
    logger.log_image(key=key, images=images, caption=captions, step=step)


def _tensorboard_images(logger: TensorBoardLogger, key: str, images: list[np.ndarray], captions: list[str],
                        step: int) -> None:
    for index, image in enumerate(images):
        logger.experiment.add_image(f"{key}/{index}", image, global_step=step, dataformats="HWC")


def _wandb_point_cloud(logger: WandbLogger, name: str, points: np.ndarray, colours: np.ndarray | None) -> None:
    import wandb  # optional dependency (the wandb extra)

    values = points if colours is None else np.concatenate([points, colours.astype(np.float32)], axis=1)
    logger.experiment.log({name: wandb.Object3D(values)})


def _tensorboard_point_cloud(logger: TensorBoardLogger, name: str, points: np.ndarray,
                             colours: np.ndarray | None) -> None:
    logger.experiment.add_mesh(name, vertices=torch.as_tensor(points)[None],
                               colors=torch.as_tensor(colours)[None] if colours is not None else None)


#: logger type -> writer; loggers not listed (CSV) are skipped
IMAGE_WRITERS: dict[type, Callable[..., None]] = {WandbLogger: _wandb_images, TensorBoardLogger: _tensorboard_images}
POINT_CLOUD_WRITERS: dict[type, Callable[..., None]] = {WandbLogger: _wandb_point_cloud,
                                                        TensorBoardLogger: _tensorboard_point_cloud}


def _writer(logger: Logger, writers: dict[type, Callable[..., None]]) -> Callable[..., None] | None:
    inner = unwrap(logger)
    return next((write for kind, write in writers.items() if isinstance(inner, kind)), None)


def _as_list(loggers: Logger | Iterable[Logger] | None) -> list[Logger]:
    if loggers is None:
        return []
    return [loggers] if isinstance(loggers, Logger) else list(loggers)


def image_loggers(loggers: Logger | Iterable[Logger] | None) -> list[Logger]:
    """The loggers that can show images (wandb, TensorBoard) and have not failed."""
    return _capable(loggers, IMAGE_WRITERS)


def _capable(loggers: Logger | Iterable[Logger] | None, writers: dict[type, Callable[..., None]]) -> list[Logger]:
    return [lg for lg in _as_list(loggers) if _writer(lg, writers) is not None and getattr(lg, "failure", None) is None]


def log_images(loggers: Logger | Iterable[Logger] | None, key: str, images: Sequence[np.ndarray],
               captions: Sequence[str] | None = None, step: int = 0) -> int:
    """Log (H, W, 3) uint8 images under ``key`` to every image-capable logger; returns how many took them (a failing
    guarded logger is switched off and not counted)."""
    captions = list(captions) if captions is not None else [str(i) for i in range(len(images))]
    return sum(_write(logger, lambda inner: _writer(inner, IMAGE_WRITERS)(inner, key, list(images), captions, step))
               for logger in image_loggers(loggers))


def log_point_cloud(loggers: Logger | Iterable[Logger] | None, ply_path_or_points: str | Path | np.ndarray,
                    name: str, colours: np.ndarray | None = None, max_points: int = MAX_VIEWER_POINTS) -> int:
    """Log a fused point cloud as a 3D object (wandb Object3D, TensorBoard mesh) to every logger that shows them.

    ply_path_or_points: a PLY file (vertices, optional red/green/blue), points (N, 3) (mm) with optional
    ``colours`` (N, 3) uint8, or (N, 6) xyz + rgb (see :func:`load_points`). At most ``max_points`` (a fixed
    random subset) are sent.
    Returns the number of loggers that took it; CSV and failed loggers are skipped, a failure is one warning.
    """
    points, colours = subsample_points(*load_points(ply_path_or_points, colours), max_points)
    return sum(_write(logger, lambda inner: _writer(inner, POINT_CLOUD_WRITERS)(inner, name, points, colours))
               for logger in _capable(loggers, POINT_CLOUD_WRITERS))
