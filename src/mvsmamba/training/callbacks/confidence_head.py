"""Fit the learned confidence head when a training run ends, so that every network the platform trains emits a
confidence that ranks its errors (docs/confidence.md), not only the shipped one."""
from __future__ import annotations

import logging
import time
from pathlib import Path
from typing import Any, Iterator, Sequence

import lightning as L
import torch
from torch.utils.data import default_collate

from mvsmamba.checkpoints import RECORD_KEY, read_checkpoint
from mvsmamba.data import MVSDataError
from mvsmamba.models.confidence import RANKING_REFERENCE
from mvsmamba.models.confidence_head import FEATURE_NAMES, LEARNED_HEAD, LearnedConfidence
from mvsmamba.training.confidence_fit import (collect, fit_head, fusion_record, head_reference, name_head,
                                              with_head)
from mvsmamba.utils.atomic import atomic_path

log = logging.getLogger(__name__)


class ConfidenceHeadFit(L.Callback):
    """When a fit ends normally (not on a stop signal), fit the network's learned confidence head
    (:class:`~mvsmamba.models.confidence_head.LearnedConfidence`), the network frozen, on the *validation* scenes,
    which training never drew: up to ``samples`` evenly spaced samples per view count of ``views`` (counts the data
    set cannot serve are left out, said so), ``pixels_per_view`` valid pixels of each. The fusion thresholds that
    suit it are calibrated on the same pixels (:func:`~mvsmamba.training.confidence_fit.head_reference`).

    The network then emits the head's confidence: the test that follows reports its ranking, and every checkpoint
    this run saved of the final weights (``last.ckpt``; the best one where it is the last epoch's) is rewritten
    with the head, its fit (``record["confidence_head"]``) and its thresholds (``record["fusion"]``). Older
    checkpoints of the run keep the training-free confidence their records name. A run that resumes a checkpoint
    with a head trains without it and fits its own at the end. ``enabled: false`` leaves the training-free one.
    """

    def __init__(self, views: Sequence[int] = (2, 3, 5), samples: int = 64, pixels_per_view: int = 8192,
                 steps: int = 3000, seed: int = 0, enabled: bool = True):
        if not views or any(int(v) < 2 for v in views):
            raise MVSDataError(f"callbacks.confidence_head.views must list view counts >= 2, got {list(views)!r}")
        for name, value in (("samples", samples), ("pixels_per_view", pixels_per_view), ("steps", steps)):
            if int(value) < 1:
                raise MVSDataError(f"callbacks.confidence_head.{name} must be >= 1, got {value!r}")
        self.views = sorted({int(v) for v in views})
        self.samples, self.pixels_per_view, self.steps = int(samples), int(pixels_per_view), int(steps)
        self.seed, self.enabled = int(seed), bool(enabled)

    def on_train_end(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        net = getattr(pl_module, "net", None)
        if not self.enabled or net is None or not hasattr(net, "confidence_head"):
            return
        found = self._fit(trainer, pl_module) if trainer.is_global_zero else None
        found = trainer.strategy.broadcast(found, src=0)  # every rank tests with the same head
        if found is None:
            return
        head = LearnedConfidence()
        head.load_state_dict(found["state"])
        net.confidence_head, net.ranking_confidence = head.to(pl_module.device), LEARNED_HEAD
        if pl_module.record:
            name_head(pl_module.record, found["fit"], found["fusion"])
        trainer.strategy.barrier()

    def _fit(self, trainer: L.Trainer, pl_module: L.LightningModule) -> dict[str, Any] | None:
        was_training = pl_module.training
        pl_module.eval()
        try:
            found = fit_on_validation(pl_module.net, trainer.datamodule, self.views, self.samples,
                                      self.pixels_per_view, self.steps, self.seed, pl_module.device)
        finally:
            pl_module.train(was_training)
        if found is None:
            return None
        head, fit, fusion = found
        run = (pl_module.record or {}).get("run") or {}
        fit["made_by"] = {"command": "training's end (callbacks.confidence_head)",
                          "global_step": int(trainer.global_step),
                          **{k: run[k] for k in ("git_commit", "git_dirty", "torch", "devices", "cpu_threads")
                             if k in run}}
        self._write(trainer, head, fit, fusion)
        return {"state": {k: v.detach().cpu().clone() for k, v in head.state_dict().items()}, "fit": fit,
                "fusion": fusion}

    @staticmethod
    def _write(trainer: L.Trainer, head: LearnedConfidence, fit: dict, fusion: dict) -> None:
        """Rewrite every checkpoint this run's checkpoint callbacks saved of the final weights with the head."""
        paths = set()
        for callback in trainer.checkpoint_callbacks:
            paths.update(p for p in (getattr(callback, "last_model_path", ""), getattr(callback, "best_model_path", ""),
                                     *getattr(callback, "best_k_models", {})) if p)
        for path in sorted(Path(p) for p in paths):
            if not path.is_file():
                continue
            checkpoint = read_checkpoint(path, allow_pickle=True)
            if checkpoint.get("global_step") != trainer.global_step or RECORD_KEY not in checkpoint:
                continue  # an earlier epoch's weights: the head was fitted to the final ones
            with atomic_path(path) as tmp:
                torch.save(with_head(checkpoint, head, fit, fusion), tmp)
            log.info("confidence head: written into %s", path)


def validation_batches(dataset, samples: int, scenes: set[str]) -> Iterator[tuple[str, dict]]:
    """(scene, batch of one sample) for up to ``samples`` evenly spaced samples of ``dataset``, each scene's name
    added to ``scenes``; samples whose files broke (None) are passed over."""
    count = len(dataset)
    for index in torch.linspace(0, count - 1, min(count, samples)).round().long().unique().tolist():
        sample = dataset[index]
        if sample is not None:
            scenes.add(str(sample["scan"]))
            yield sample["scan"], default_collate([sample])


def fit_on_validation(net, datamodule, views: Sequence[int] = (2, 3, 5), samples: int = 64,
                      pixels_per_view: int = 8192, steps: int = 3000, seed: int = 0,
                      device: torch.device | str | None = None) -> tuple[LearnedConfidence, dict, dict] | None:
    """(head, fit, fusion): a learned confidence head fitted to ``net`` (in eval mode, frozen) on ``datamodule``'s
    validation split (:meth:`~mvsmamba.data.datamodule.MVSDataModule.dataset_at`) at each of ``views`` it can serve, and the
    fusion thresholds calibrated on the same pixels; what :class:`ConfidenceHeadFit` does when training ends. None
    (said so) where there is nothing to fit on."""
    if not hasattr(datamodule, "dataset_at") or not datamodule.scans.get("val"):
        log.warning("confidence head: no validation scenes to fit it on; the network keeps the training-free "
                    "confidence (`mvsmamba-fit-confidence CKPT --output FITTED.ckpt` fits one, docs/confidence.md)")
        return None
    start, scenes, rows = time.perf_counter(), set(), {}
    for count in sorted({int(v) for v in views}):
        try:
            dataset = datamodule.dataset_at("val", count)
        except (MVSDataError, ValueError) as error:
            log.info("confidence head: no validation samples at %d views (%s)", count, error)
            continue
        found = collect(net, validation_batches(dataset, samples, scenes), pixels_per_view, seed=seed + count,
                        device=device)
        if len(found[0]):
            rows[count] = found
    if not rows:
        log.warning("confidence head: the validation scenes have no valid pixels; the network keeps the "
                    "training-free confidence")
        return None
    head = LearnedConfidence()
    features = torch.cat([found[0] for found in rows.values()])
    fit = fit_head(head, features, torch.cat([found[1] for found in rows.values()]), steps=steps, seed=seed)
    with torch.no_grad():
        emitted = {v: head.blended(found[0], found[2]) for v, found in rows.items()}
    reference = head_reference(emitted, {v: found[2] for v, found in rows.items()})
    named = sorted(scenes)
    clearance = float(getattr(getattr(datamodule, "generator", None), "camera_clearance", 0.0) or 0.0)
    fusion = fusion_record(emitted, named, clearance, reference,
                           kept_as=f"the training-free confidence > {RANKING_REFERENCE[1]:g}")
    fit.update({"blend": round(float(head.blend), 4), "scenes": f"{named[0]}..{named[-1]}", "split": "val",
                "camera_clearance": clearance, "views": sorted(rows), "planes": None, "pixels": int(len(features)),
                "pixels_by_views": {str(v): len(found[0]) for v, found in rows.items()},
                "pixels_per_view": pixels_per_view, "samples": samples, "steps": steps, "seed": seed,
                "features": list(FEATURE_NAMES), "fit_time_s": round(time.perf_counter() - start, 1)})
    log.info("confidence head: fitted on %s pixels of %s at %s views in %.0f s (L1 of log(1 + error %%) %.3f -> "
             "%.3f); fusion thresholds %s", f"{len(features):,}", fit["scenes"], "/".join(map(str, sorted(rows))),
             fit["fit_time_s"], fit["first_loss"], fit["last_loss"], fusion["thresholds"])
    return head, fit, fusion
