"""What the entry points run: build everything from the composed config, train or evaluate, report the metrics."""
from __future__ import annotations

import json
import logging
from pathlib import Path
from typing import Any, Callable

import hydra
import lightning as L
from hydra.core.hydra_config import HydraConfig
from lightning.pytorch.utilities.exceptions import SIGTERMException
from omegaconf import DictConfig
from rich.console import Console
from rich.table import Table

from mvsmamba.callbacks import DepthMetricsCallback, EfficiencyCallback
from mvsmamba.checkpoints import CheckpointError
from mvsmamba.data import MVSDataError
from mvsmamba import host_memory

log = logging.getLogger(__name__)

#: errors caused by what the user gave (paths, files, sizes): reported as one line, without a traceback
INPUT_ERRORS = (FileNotFoundError, MVSDataError, CheckpointError)


#: exit status of a run stopped by SIGTERM/SIGUSR1 after saving its checkpoint (128 + SIGTERM, as the shell reports)
PREEMPTED_EXIT_STATUS = 143


def run(task: Callable[[DictConfig], Any], cfg: DictConfig) -> Any:
    """Run an entry point's task; bad input ends the process with a one-line message and exit status 1, a stop
    signal (checkpoint saved by :class:`~mvsmamba.callbacks.PreemptionCheckpoint`) with status 143."""
    host_memory.configure(cfg)
    try:
        return task(cfg)
    except INPUT_ERRORS as error:
        raise SystemExit(f"error: {error}") from None
    except SIGTERMException:
        log.warning("run stopped by a signal; resume it with ckpt_path=last")
        raise SystemExit(PREEMPTED_EXIT_STATUS) from None


def _instantiate_dict(cfg: DictConfig | None) -> list[Any]:
    """Instantiate every entry of a group like callbacks/logger that holds named ``_target_`` nodes."""
    if not cfg:
        return []
    return [hydra.utils.instantiate(node) for node in cfg.values() if node is not None and "_target_" in node]


def build(cfg: DictConfig) -> tuple[L.LightningDataModule, L.LightningModule, L.Trainer]:
    """Data module, LightningModule and Trainer from a config composed from conf/train.yaml or conf/eval.yaml."""
    L.seed_everything(cfg.seed, workers=True)
    datamodule = hydra.utils.instantiate(cfg.data)
    model = hydra.utils.instantiate(cfg.model)
    callbacks = _instantiate_dict(cfg.get("callbacks"))
    loggers = _instantiate_dict(cfg.get("logger"))
    trainer = hydra.utils.instantiate(cfg.trainer, callbacks=callbacks, logger=loggers or False)
    return datamodule, model, trainer


def _callback_results(trainer: L.Trainer, kind: type) -> dict:
    return next((c.results for c in trainer.callbacks if isinstance(c, kind)), {})


def _depth_metrics(trainer: L.Trainer) -> dict[str, dict[str, float]]:
    return _callback_results(trainer, DepthMetricsCallback)


def print_metrics(results: dict[str, dict[str, float]], title: str) -> None:
    """A table of depth metrics per split (MAE/RMSE mm, precision %)."""
    if not results:
        return
    names = list(next(iter(results.values())))
    table = Table(title=title)
    table.add_column("split")
    for name in names:
        table.add_column(name.replace("_", " "), justify="right")
    for split, values in results.items():
        table.add_row(split, *(f"{values[n]:.3f}" for n in names))
    Console().print(table)


def write_results(cfg: DictConfig, results: dict, n_params: int, efficiency: dict | None = None,
                  **extra: Any) -> Path:
    """``results.json`` in the run's output folder: the overrides that define the run, its size and its metrics
    (what :mod:`mvsmamba.report` reads back from a multirun)."""
    overrides = list(HydraConfig.get().overrides.task) if HydraConfig.initialized() else []
    record = {"task": cfg.get("task_name"), "overrides": overrides,
              "choices": {k: v for k, v in (HydraConfig.get().runtime.choices.items() if HydraConfig.initialized()
                                            else {}) if not k.startswith("hydra")},
              "seed": cfg.get("seed"), "params": n_params, "metrics": results, "efficiency": efficiency or {},
              **extra}
    path = Path(cfg.paths.output_dir) / "results.json"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(record, indent=2, default=str))
    return path


def run_info() -> dict[str, Any]:
    """What produced a run: git commit (and whether the tree was dirty), versions, platform."""
    import platform
    import subprocess

    import torch

    def git(*args: str) -> str | None:
        try:
            out = subprocess.run(["git", *args], cwd=Path(__file__).resolve().parent, capture_output=True, text=True,
                                 timeout=10)
        except (OSError, subprocess.SubprocessError):
            return None
        return out.stdout.strip() if out.returncode == 0 else None

    status = git("status", "--porcelain")
    return {"git_commit": git("rev-parse", "HEAD"), "git_dirty": bool(status) if status is not None else None,
            "python": platform.python_version(), "platform": platform.platform(), "torch": torch.__version__,
            "lightning": L.__version__, "cuda": torch.version.cuda if torch.cuda.is_available() else None,
            "devices": torch.cuda.get_device_name(0) if torch.cuda.is_available() else platform.processor()}


def resolve_checkpoint(cfg: DictConfig) -> str | None:
    """``ckpt_path=last`` means the newest ``last.ckpt`` of this task's earlier runs; other values pass through."""
    path = cfg.get("ckpt_path")
    if path != "last":
        return path
    runs = Path(cfg.paths.log_dir) / str(cfg.task_name)
    candidates = [p for p in runs.rglob("checkpoints/last.ckpt")
                  if Path(cfg.paths.output_dir).resolve() not in p.resolve().parents]
    if not candidates:
        raise FileNotFoundError(f"ckpt_path=last: no earlier run of {cfg.task_name!r} has a last.ckpt under {runs}")
    newest = max(candidates, key=lambda p: p.stat().st_mtime)
    log.info("resuming from %s", newest)
    return str(newest)


def train(cfg: DictConfig) -> dict[str, dict[str, float]]:
    """Fit (validating every epoch), then evaluate the final weights on the test scans when cfg.test."""
    output_dir = Path(cfg.paths.output_dir)
    output_dir.mkdir(parents=True, exist_ok=True)
    (output_dir / "run_info.json").write_text(json.dumps(run_info(), indent=2))
    ckpt_path = resolve_checkpoint(cfg)
    datamodule, model, trainer = build(cfg)
    n_params = sum(p.numel() for p in model.net.parameters())
    log.info("network: %s parameters", f"{n_params:,}")
    trainer.fit(model, datamodule=datamodule, ckpt_path=ckpt_path)
    if cfg.get("test"):
        trainer.test(model, datamodule=datamodule)
    results = _depth_metrics(trainer)
    print_metrics(results, f"depth metrics ({n_params:,} parameters)")
    if trainer.is_global_zero:  # under DDP every rank gets here; one writes
        write_results(cfg, results, n_params, _callback_results(trainer, EfficiencyCallback),
                      skipped_steps=model.skipped_steps, bad_samples=model.bad_samples)
    return results


def _test_dataset(datamodule) -> Any:
    datamodule.setup("test")
    return datamodule.datasets["test"]


def _skip_written(datamodule, predictions: Path) -> list[int]:
    """Leave out of the test set the samples whose outputs an earlier run wrote; returns the indices kept."""
    from torch.utils.data import Subset

    from mvsmamba.callbacks.predictions import is_written

    dataset = _test_dataset(datamodule)
    keys = [dataset.sample_key(i) for i in range(len(dataset))]
    keep = [i for i, (scan, ref) in enumerate(keys) if not is_written(predictions / scan, ref)]
    if len(keep) < len(dataset):
        log.info("%d of %d views already written under %s (eval.overwrite=true redoes them)",
                 len(dataset) - len(keep), len(dataset), predictions)
        datamodule.datasets["test"] = Subset(dataset, keep)
    return keep


def _fusion_for(cfg: DictConfig, scan: str) -> Any:
    """The configured fusion; a per-scene config (``scene: auto``, Tanks) takes the scan's folder name."""
    node = cfg.fusion
    if node.get("scene") == "auto":
        return hydra.utils.instantiate(node, scene=Path(scan).name)
    return hydra.utils.instantiate(node)


def fuse_predictions(cfg: DictConfig, predictions: Path, points: Path, scans: list[str]) -> dict[str, dict]:
    """Fuse every scan's prediction folder into ``points/{scan}.ply`` (+ ``.json`` sidecar with the settings)."""
    import torch
    from rich.progress import track

    from mvsmamba.fusion import fuse_scan

    device = "cuda" if torch.cuda.is_available() else "cpu"
    records = {}
    for scan in track(scans, description="fusing scans", disable=len(scans) < 2):
        fusion = _fusion_for(cfg, scan)
        record = fuse_scan(predictions / scan, fusion, points / f"{scan}.ply", device=device)
        if record["points"] == 0:
            raise MVSDataError(f"fusion of {scan} kept no point: {fusion.settings()} removed everything "
                               "(lower fusion.confidence_threshold, or check the predictions)")
        log.info("%s: %s points (%s fusion)", scan, f"{record['points']:,}", fusion.method)
        records[scan] = record
    return records


def point_cloud_metrics(cfg: DictConfig, points: Path, scans: list[str]) -> dict[str, dict]:
    """DTU accuracy/completeness (mm) when ``eval.dtu_gt_dir`` is set, Tanks-and-Temples P/R/F (%) when
    ``eval.tanks_gt_dir`` is; per scan and mean, each with the fusion settings that produced it."""
    results: dict[str, dict] = {}
    if cfg.eval.get("dtu_gt_dir"):
        from mvsmamba.evaluation.dtu import evaluate_scans

        rows = evaluate_scans(points, cfg.eval.dtu_gt_dir, scans,
                              output=points / "dtu_eval.csv")
        results["dtu"] = {r["scan"]: {k: r[k] for k in ("acc", "comp", "overall", "points", "fusion")} for r in rows}
    if cfg.eval.get("tanks_gt_dir"):
        from mvsmamba.evaluation.tanks import evaluate_scene

        results["tanks"] = {scan: {k: v for k, v in evaluate_scene(points / f"{scan}.ply", cfg.eval.tanks_gt_dir,
                                                                  Path(scan).name).items()
                                   if k in ("precision", "recall", "fscore", "tau", "fusion")} for scan in scans}
    return results


def evaluate(cfg: DictConfig) -> dict[str, dict[str, float]]:
    """Test a checkpoint on the data set's test scans: depth metrics where there is ground truth, depth and
    confidence maps (``eval.outputs``), fused point clouds (``eval.fuse``) and their DTU / Tanks scores."""
    from mvsmamba.callbacks.predictions import PredictionWriter, write_scan_pairs
    from mvsmamba.checkpoints import load_checkpoint_weights

    output_dir = Path(cfg.paths.output_dir)
    output_dir.mkdir(parents=True, exist_ok=True)
    (output_dir / "run_info.json").write_text(json.dumps(run_info(), indent=2))
    ckpt_path = resolve_checkpoint(cfg)
    datamodule, model, trainer = build(cfg)
    if ckpt_path is not None:
        load_checkpoint_weights(model, ckpt_path, cfg.get("ckpt_format", "native"))
    else:
        log.warning("ckpt_path=null: evaluating an untrained network")
    eval_cfg = cfg.eval
    predictions = Path(eval_cfg.get("output_dir") or output_dir) / "predictions"
    points = predictions.parent / "points"
    writer, run_test = None, True
    if eval_cfg.get("outputs", True):
        writer = PredictionWriter(predictions, png=eval_cfg.get("png", True))
        trainer.callbacks.append(writer)
        if not eval_cfg.get("overwrite", False):
            run_test = bool(_skip_written(datamodule, predictions))
    if run_test:
        trainer.test(model, datamodule=datamodule)
    results = dict(_depth_metrics(trainer))
    print_metrics(results, "depth metrics")
    record: dict[str, Any] = {"checkpoint": ckpt_path, "ckpt_format": cfg.get("ckpt_format", "native")}
    if writer is not None:
        dataset = _test_dataset(datamodule)
        dataset = getattr(dataset, "dataset", dataset)
        scans = list(dict.fromkeys(dataset.sample_key(i)[0] for i in range(len(dataset))))
        scans = [scan for scan in scans if (predictions / scan / "depth_est").is_dir()]
        for scan in scans:  # the views written, by this run or earlier ones
            write_scan_pairs(predictions / scan, dataset.scan_pairs(scan))
        record["predictions"] = str(predictions)
        if eval_cfg.get("fuse", True):
            from mvsmamba.loggers import log_point_cloud

            fused = fuse_predictions(cfg, predictions, points, scans)
            for scan, r in fused.items():  # 3D objects for the loggers that show them (wandb, tensorboard)
                log_point_cloud(trainer.loggers, r["ply"], f"points/{scan}")
            record["fusion"] = {scan: {k: r[k] for k in ("ply", "points", "fusion")} for scan, r in fused.items()}
            record["point_clouds"] = point_cloud_metrics(cfg, points, scans)
    n_params = sum(p.numel() for p in model.net.parameters())
    write_results(cfg, results, n_params, _callback_results(trainer, EfficiencyCallback), **record)
    return results
