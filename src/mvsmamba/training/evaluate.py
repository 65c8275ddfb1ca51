"""Evaluation: test a checkpoint on the data set's test scans; depth metrics where there is ground truth, depth and
confidence maps in a prediction folder (:mod:`mvsmamba.data.predictions`), fused point clouds and their scores.

``eval.py ckpt_path=<file>`` rebuilds the network the file records, on the data it records unless the run chooses
another (:mod:`mvsmamba.training.data_choice`).
"""
from __future__ import annotations

import contextlib
import logging
from pathlib import Path
from typing import Any

import lightning as L
import torch
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig, OmegaConf
from torch.utils.data import Subset

from mvsmamba.checkpoints import CheckpointError, load_checkpoint_weights, read_checkpoint
from mvsmamba.checkpoints.digest import weights_digest
from mvsmamba.checkpoints.records import (
    RECORD_KEY,
    apply_to_config,
    describe_network,
    describe_view_counts,
    network_config,
    network_of,
    trained_view_counts,
)
from mvsmamba.data import MVSDataError
from mvsmamba.data.predictions import claim_output_dir, is_written, views_records, write_scan_pairs
from mvsmamba.models.mvsmamba import depth_parameters
from mvsmamba.metrics import metrics_from_views, scene_metrics
from mvsmamba.photos.report import after_evaluation
from mvsmamba.runs.results import write_results
from mvsmamba.training.adaptation import adapt_for_evaluation
from mvsmamba.training.callbacks import DepthMetricsCallback, EfficiencyCallback
from mvsmamba.training.callbacks.metrics import with_scene_ranking
from mvsmamba.training.callbacks.predictions import PredictionWriter
from mvsmamba.training.data_choice import choose_data
from mvsmamba.training.fit import build, shipped_checkpoint, start_run
from mvsmamba.training.loggers import log_point_cloud
from mvsmamba.training.point_clouds import fuse_predictions, point_cloud_metrics, resolve_fusion_threshold
from mvsmamba.training.tables import callback_results, print_metrics, print_scene_metrics
from mvsmamba.utils.locks import FolderBusyError, acquire

log = logging.getLogger(__name__)


def _test_dataset(datamodule) -> Any:
    datamodule.prepare_data()  # a generated set is generated before anything reads it
    datamodule.setup("test")
    dataset = datamodule.datasets["test"]
    return getattr(dataset, "dataset", dataset)


def _load_for_evaluation(cfg: DictConfig) -> tuple[str | None, dict | None, str | None]:
    """The checkpoint to evaluate (path, its contents when native, and where the data comes from: see
    :func:`~mvsmamba.training.data_choice.choose_data`); a native checkpoint's recorded network replaces the configured one in ``cfg`` (explicit
    overrides that contradict it are an error), and its recorded data the default data."""
    ckpt_path = cfg.get("ckpt_path")
    if ckpt_path == "last":
        raise CheckpointError("ckpt_path=last resumes a training run of the same experiment; eval.py takes the "
                              "checkpoint file to evaluate (e.g. logs/train/runs/<run>/checkpoints/last.ckpt)")
    if ckpt_path is None:
        return None, None, None
    if cfg.get("ckpt_format", "native") != "native":
        return ckpt_path, None, choose_data(cfg, {}, str(ckpt_path))
    ckpt_path = shipped_checkpoint(ckpt_path)
    checkpoint = read_checkpoint(ckpt_path, allow_pickle=True)
    record = dict(checkpoint.get(RECORD_KEY) or {})
    network = network_of(checkpoint)
    if network is None:
        log.warning("%s records no network (an older checkpoint): building the configured one", ckpt_path)
        return ckpt_path, checkpoint, choose_data(cfg, record, str(ckpt_path))
    overrides = list(HydraConfig.get().overrides.task) if HydraConfig.initialized() else []
    apply_to_config(cfg, network, overrides, str(ckpt_path), record.get("choices"))
    data = choose_data(cfg, record, str(ckpt_path))
    trained = record.get("input") or {}
    eval_views = cfg.data.get("eval_n_views") or cfg.data.get("n_views")
    counts = trained_view_counts(record)
    log.info("built the network %s records: %s%s", ckpt_path, describe_network(network, record.get("choices")),
             f", trained on {describe_view_counts(counts)} views at {trained['height']}x{trained['width']}"
             if trained and counts else "")
    if counts and eval_views and not counts[0] <= int(eval_views) <= counts[1]:
        log.warning("evaluating with %d views; %s was trained with %s", int(eval_views), ckpt_path,
                    describe_view_counts(counts))
    return ckpt_path, checkpoint, data


def _producer(cfg: DictConfig, model: L.LightningModule) -> dict[str, Any]:
    """What decides the maps an evaluation writes: the weights, the network, the test data and its options."""
    data = OmegaConf.to_container(cfg.data, resolve=True)
    # what only training reads (the data seed drives training draws: test samples are deterministic)
    for key in ("batch_size", "eval_batch_size", "num_workers", "train_scans", "val_scans", "train_options",
                "train_samples_per_epoch", "skip_bad_samples", "check_files", "seed"):
        data.pop(key, None)
    # where a photo folder's SfM model is cached and how many threads made it: not what the views show
    options = data.get("options") or {}
    options.pop("fallback_cache_dir", None)
    (options.get("sfm") or {}).pop("num_threads", None)
    return {"weights": weights_digest(model.net.state_dict()), "network": network_config(cfg), "data": data,
            "checkpoint_format": cfg.get("ckpt_format", "native")}


def _write_predictions(cfg: DictConfig, datamodule, model, trainer, predictions: Path,
                       thresholds) -> tuple[dict, list[str], dict]:
    """Test into ``predictions`` (views of the same producer reused); metrics over every view's record: the
    split's, the scans tested, and the metrics per scan."""
    overwrite = bool(cfg.eval.get("overwrite", False))
    producer = claim_output_dir(predictions, _producer(cfg, model), overwrite)
    png = bool(cfg.eval.get("png", True))
    ranking = cfg.get("fusion") is not None and cfg.fusion.get("confidence") == "ranking"
    writer = PredictionWriter(predictions, png=png, producer=producer, thresholds=thresholds,
                              reliability_threshold=float(cfg.fusion.confidence_threshold) if ranking else None)
    trainer.callbacks.append(writer)
    for callback in trainer.callbacks:  # the per-scene figures come from the views' records, reused ones included
        if isinstance(callback, DepthMetricsCallback):
            callback.per_scene = False
    dataset = _test_dataset(datamodule)
    keys = [dataset.sample_key(i) for i in range(len(dataset))]
    keep = [i for i, (scan, ref) in enumerate(keys)
            if overwrite or not is_written(predictions / scan, ref, producer, png)]
    if len(keep) < len(keys):
        log.info("%d of %d views already written under %s by this producer (eval.overwrite=true redoes them)",
                 len(keys) - len(keep), len(keys), predictions)
        datamodule.datasets["test"] = Subset(dataset, keep)
    if keep:
        trainer.test(model, datamodule=datamodule, verbose=False)
    records, missing = views_records(predictions, keys, producer)
    if missing:  # trainer.limit_test_batches, or views that failed
        log.warning("%d of %d views of the test split are not written (e.g. %s/%08d): the metrics cover the other "
                    "%d", len(missing), len(keys), *missing[0], len(records))
    # the split's figures from the views' records alone, reused or computed now (not the callback's: those cover
    # only the views tested in this process)
    view_metrics = metrics_from_views(records, thresholds)
    results = {"test": view_metrics} if view_metrics else {}
    absent = set(missing)
    scenes = scene_metrics(zip((scan for scan, ref in keys if (scan, ref) not in absent), records), thresholds)
    # the ranking of the views computed now (a scene with reused views gets none)
    ranked = next((c.scene_ranking for c in trainer.callbacks if isinstance(c, DepthMetricsCallback)), {})
    scenes = with_scene_ranking(scenes, ranked)
    scans = list(dict.fromkeys(scan for scan, _ in keys))
    for scan in scans:
        write_scan_pairs(predictions / scan, dataset.scan_pairs(scan), producer)
    return results, scans, scenes


def evaluate(cfg: DictConfig) -> dict[str, dict[str, float]]:
    """Test a checkpoint on the data set's test scans: depth metrics where there is ground truth, depth and
    confidence maps (``eval.outputs``), fused point clouds (``eval.fuse``) and their DTU / Tanks scores.

    With outputs written, the views an earlier evaluation of the same producer (weights, network, data options)
    wrote into ``eval.output_dir`` are reused, and the depth metrics are computed from every view's record, so a
    resumed evaluation reports the same numbers as an uninterrupted one. A folder of another producer is an error
    (``eval.overwrite=true`` redoes every view there)."""
    ckpt_path, checkpoint, data = _load_for_evaluation(cfg)
    run = start_run(cfg)  # after the checkpoint chose the network and the data: run_info.json records those
    datamodule, model, trainer = build(cfg, run)
    if ckpt_path is not None:
        load_checkpoint_weights(model, checkpoint if checkpoint is not None else ckpt_path,
                                cfg.get("ckpt_format", "native"), origin=str(ckpt_path))
    else:
        log.warning("ckpt_path=null: evaluating an untrained network")
    output_dir = Path(cfg.eval.get("output_dir") or cfg.paths.output_dir)
    record: dict[str, Any] = {"checkpoint": ckpt_path, "ckpt_format": cfg.get("ckpt_format", "native"),
                              "data": data}
    chosen = resolve_fusion_threshold(cfg, (checkpoint or {}).get(RECORD_KEY), str(ckpt_path) if ckpt_path else None)
    if chosen is not None:
        record["fusion_threshold"] = chosen
    if cfg.eval.get("adapt", {}).get("steps", 0) > 0:  # to the test scenes' own images, no labels (docs/pretrained.md)
        record["adaptation"] = adapt_for_evaluation(model, datamodule, cfg.eval.adapt, cfg.get("seed", 0))
    thresholds = next((c.thresholds for c in trainer.callbacks if isinstance(c, DepthMetricsCallback)), (1, 2, 4))
    if not cfg.eval.get("outputs", True):
        trainer.test(model, datamodule=datamodule, verbose=False)
        results = callback_results(trainer, DepthMetricsCallback)
        scenes = callback_results(trainer, DepthMetricsCallback, "scenes")
        print_metrics(results, "depth metrics")
    else:
        predictions = output_dir / "predictions"
        try:
            lock = acquire(predictions, shared=False, wait=False)  # one evaluation writes a folder at a time
        except FolderBusyError as error:
            raise MVSDataError(f"{error}: another evaluation is writing there; wait for it or use another "
                               "eval.output_dir") from None
        with contextlib.closing(lock):
            results, scans, scenes = _write_predictions(cfg, datamodule, model, trainer, predictions, thresholds)
        writer = next(c for c in trainer.callbacks if isinstance(c, PredictionWriter))
        if writer.unreliable:
            record["unreliable_views"] = writer.unreliable
        print_metrics(results, "depth metrics")
        record["predictions"] = str(predictions)
        if cfg.eval.get("fuse", True):
            fused = fuse_predictions(cfg, predictions, output_dir / "points", scans)
            for scan, r in fused.items():  # 3D objects for the loggers that show them (wandb, tensorboard)
                if r["ply"] is not None:
                    log_point_cloud(trainer.loggers, r["ply"], f"points/{scan}")
            record["fusion"] = {scan: {k: r[k] for k in ("ply", "points", "fusion")} for scan, r in fused.items()}
            record["point_clouds"] = point_cloud_metrics(cfg, output_dir / "points",
                                                         [s for s, r in fused.items() if r["points"]])
    record.update(after_evaluation(datamodule, trainer, output_dir, record))  # data=photos: index, pictures
    print_scene_metrics(scenes)
    n_params = depth_parameters(model.net)
    write_results(cfg, results, n_params, callback_results(trainer, EfficiencyCallback),
                  cpu_threads=torch.get_num_threads(), scenes={"test": scenes} if scenes else {},
                  sparsification=callback_results(trainer, DepthMetricsCallback, "sparsification"), **record)
    return results
