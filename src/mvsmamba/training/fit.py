"""Training: build everything from the composed config, find the checkpoint a run resumes or the weights it
starts from, fit, test, and report the metrics.

Every run writes ``run_info.json`` (:func:`mvsmamba.runs.run_record`: the experiment, its fingerprint, the job, the
environment) and ``results.json`` (:mod:`mvsmamba.runs.results`); every checkpoint it saves carries the network and
the run (:mod:`mvsmamba.checkpoints.records`). ``train.py ckpt_path=last`` resumes the checkpoint of this experiment
only (:mod:`mvsmamba.checkpoints.resume`).
"""
from __future__ import annotations

import logging
from pathlib import Path
from typing import Any

import hydra
import lightning as L
import torch
from omegaconf import DictConfig

from mvsmamba.checkpoints import check_resumable, find_resume_checkpoint, load_checkpoint_weights, read_checkpoint
from mvsmamba.checkpoints.records import make_record, network_config
from mvsmamba.data import MVSDataError
from mvsmamba.models.mvsmamba import depth_parameters
from mvsmamba.pretrained import recorded_checkpoint
from mvsmamba.runs import run_record
from mvsmamba.runs.results import RUN_INFO_FILE, hydra_choices, write_json, write_results
from mvsmamba.training.callbacks import DepthMetricsCallback, EfficiencyCallback
from mvsmamba.training.tables import callback_results, print_metrics

log = logging.getLogger(__name__)


def instantiate_group(cfg: DictConfig | None) -> list[Any]:
    """Instantiate every entry of a group like callbacks/logger that holds named ``_target_`` nodes."""
    if not cfg:
        return []
    return [hydra.utils.instantiate(node) for node in cfg.values() if node is not None and "_target_" in node]


def build(cfg: DictConfig, run: dict | None = None) -> tuple[L.LightningDataModule, L.LightningModule, L.Trainer]:
    """Data module, LightningModule and Trainer from a config composed from conf/train.yaml or conf/eval.yaml; the
    module records the network and ``run`` (default: this run's record) in every checkpoint it saves."""
    L.seed_everything(cfg.seed, workers=True)
    datamodule = hydra.utils.instantiate(cfg.data)
    model = hydra.utils.instantiate(cfg.model)
    model.record = make_record(cfg, run if run is not None else run_record(cfg), hydra_choices())
    callbacks = instantiate_group(cfg.get("callbacks"))
    loggers = instantiate_group(cfg.get("logger"))
    trainer = hydra.utils.instantiate(cfg.trainer, callbacks=callbacks, logger=loggers or False)
    return datamodule, model, trainer


def start_run(cfg: DictConfig) -> dict:
    """Create the output folder and write ``run_info.json``; returns the run's record."""
    output_dir = Path(cfg.paths.output_dir)
    output_dir.mkdir(parents=True, exist_ok=True)
    record = run_record(cfg)
    write_json(output_dir / RUN_INFO_FILE, record)
    return record


def resolve_checkpoint(cfg: DictConfig, run: dict | None = None) -> str | None:
    """``ckpt_path=last``: the newest ``last.ckpt`` written by a run of this experiment (see
    :mod:`mvsmamba.checkpoints.resume`); other values pass through."""
    path = cfg.get("ckpt_path")
    if path != "last":
        return path
    return str(find_resume_checkpoint(cfg.paths.log_dir, cfg.task_name, run or run_record(cfg)))


def shipped_checkpoint(path: Any) -> Any:
    """``pretrained`` names the checkpoint shipped in the package (:mod:`mvsmamba.pretrained`), checked against its
    sidecar; other paths pass."""
    if str(path) != "pretrained":
        return path
    return str(recorded_checkpoint())


def starting_point(cfg: DictConfig, model: L.LightningModule, ckpt_path: str | None) -> None:
    """Check the checkpoint a run resumes (``ckpt_path``), or load the weights it starts from (``init_from``),
    against the run's own network, and record which in the module's record."""
    if ckpt_path is not None:  # checked here (digest included); Lightning reads the file again to resume it
        theirs = check_resumable(ckpt_path, model.net, network_config(cfg))
        model.record["run"]["resumed_from"] = str(ckpt_path)
        log.info("resuming %s (written by %s)", ckpt_path, (theirs.get("run") or {}).get("output_dir", "an older run"))
    elif cfg.get("init_from"):
        init_from = shipped_checkpoint(cfg.init_from)
        checkpoint = read_checkpoint(init_from, allow_pickle=True)  # read (and its digest checked) once
        check_resumable(init_from, model.net, network_config(cfg), needs_training_state=False, checkpoint=checkpoint)
        load_checkpoint_weights(model, checkpoint, origin=str(init_from))
        model.record["run"]["initialised_from"] = str(init_from)
        log.info("starting from the weights of %s (fresh optimizer and schedule)", init_from)


def _check_views(n_views: Any) -> None:
    if isinstance(n_views, bool) or not isinstance(n_views, int) or n_views < 2:
        raise MVSDataError(f"test_views must list view counts >= 2 (a reference and a source), got {n_views!r}")


def train(cfg: DictConfig) -> dict[str, dict[str, float]]:
    """Fit (validating every epoch), then evaluate the final weights on the test scans when cfg.test."""
    run = start_run(cfg)
    ckpt_path = resolve_checkpoint(cfg, run)
    datamodule, model, trainer = build(cfg, run)
    n_params = depth_parameters(model.net)
    log.info("network: %s parameters", f"{n_params:,}")
    starting_point(cfg, model, ckpt_path)
    trainer.fit(model, datamodule=datamodule, ckpt_path=ckpt_path)
    # the fit's wall time, summed over the runs this one resumes (the efficiency callback keeps the clock)
    clock = next((c for c in trainer.callbacks if isinstance(c, EfficiencyCallback)), None)
    per_view_count, scenes = {}, {}
    if cfg.get("test") and cfg.get("test_views"):  # the views table: one trained model, several test-view counts
        for n_views in cfg.test_views:
            _check_views(n_views)
            datamodule.eval_n_views = int(n_views)
            datamodule.datasets.pop("test", None)
            trainer.test(model, datamodule=datamodule, verbose=False)
            per_view_count[f"test@{int(n_views)}"] = dict(callback_results(trainer, DepthMetricsCallback)["test"])
            scenes[f"test@{int(n_views)}"] = callback_results(trainer, DepthMetricsCallback, "scenes")
    elif cfg.get("test"):
        trainer.test(model, datamodule=datamodule, verbose=False)
        scenes["test"] = callback_results(trainer, DepthMetricsCallback, "scenes")
    results = dict(callback_results(trainer, DepthMetricsCallback))
    if per_view_count:
        results.pop("test", None)
        results.update(per_view_count)
    if trainer.is_global_zero:  # under DDP every rank gets here; one prints and writes
        print_metrics(results, f"depth metrics ({n_params:,} parameters)")
        write_results(cfg, results, n_params, callback_results(trainer, EfficiencyCallback),
                      cpu_threads=torch.get_num_threads(),
                      scenes={split: values for split, values in scenes.items() if values},
                      sparsification=callback_results(trainer, DepthMetricsCallback, "sparsification"),
                      skipped_steps=model.skipped_steps,
                      # training samples left out: by the file check before the first step, and while training
                      bad_samples=datamodule.file_check.get("left_out", {}).get("train", 0) + model.bad_samples,
                      data_check=datamodule.file_check or None,
                      input=(model.record or {}).get("input"),
                      run={"git_commit": run.get("git_commit"), "git_dirty": run.get("git_dirty"),
                           "devices": run.get("devices"), "epochs": trainer.current_epoch,
                           "steps": trainer.global_step,
                           "fit_time_s": round(clock.fit_seconds(), 1) if clock is not None else None,
                           "resumed_from": str(ckpt_path) if ckpt_path else None,
                           "test_views": [int(v) for v in cfg.get("test_views") or []] or None,
                           "eval_n_views": datamodule.eval_n_views})
    return results


def optimized_value(results: dict[str, dict[str, float]] | None, name: str | None) -> float | None:
    """The metric a hyper-parameter search optimises (``optimized_metric``, e.g. ``val/mae``) from a run's
    results; None without a name or for a failed run. A name the run did not measure is an error listing those
    it did."""
    if not name or results is None:
        return None
    split, _, metric = str(name).partition("/")
    if metric not in results.get(split, {}):
        measured = ", ".join(f"{s}/{m}" for s, values in results.items() for m in values) or "none"
        raise MVSDataError(f"optimized_metric={name} was not measured by this run (measured: {measured})")
    return float(results[split][metric])
