"""Fitting a network's learned confidence head (:class:`mvsmamba.models.confidence_head.LearnedConfidence`), the
network frozen: the pixels it learns from, the fit, the fusion thresholds that suit it, and the checkpoint that
carries it. Used after training by :class:`mvsmamba.training.callbacks.ConfidenceHeadFit` and, for any checkpoint,
by ``mvsmamba-fit-confidence``.
"""
from __future__ import annotations

import copy
from typing import Any, Iterable, Mapping, Sequence

import torch

from mvsmamba.checkpoints import RECORD_KEY
from mvsmamba.checkpoints.digest import stamp
from mvsmamba.models.confidence import RANKING_REFERENCE
from mvsmamba.models.confidence_head import LEARNED_HEAD, confidence_columns, target_log_error


def collect(net, batches: Iterable[tuple[str, Mapping[str, Any]]], pixels_per_view: int, seed: int = 0,
            device: torch.device | str | None = None) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """(features (N, F) float32, errors (N,) %, training-free confidence (N,)): the head's features, the network's
    relative depth error and its training-free ranking confidence at up to ``pixels_per_view`` valid pixels of
    every batch of ``batches`` ((scene, batch) pairs; a batch of one sample is one view), drawn with ``seed``;
    batches moved to ``device`` (None: as they come)."""
    generator = torch.Generator().manual_seed(seed)
    features, errors, training_free = [], [], []
    for _, batch in batches:
        if device is not None:
            batch = _to(batch, device)
        with torch.no_grad():
            outputs = net(batch["imgs"], batch["proj_matrices"], batch["depth_values"])
            table, free = confidence_columns(outputs, batch["imgs"], batch["proj_matrices"], batch["depth_values"])
        valid = batch["mask"]["stage4"] > 0.5
        gt = batch["depth"]["stage4"]
        error = 100.0 * (outputs["depth"] - gt).abs() / gt.clamp_min(1e-12)
        rows, error, free = table[valid], error[valid].float(), free[valid].float()
        keep = torch.randperm(len(rows), generator=generator)[:pixels_per_view].to(rows.device)
        features.append(rows[keep].cpu())
        errors.append(error[keep].cpu())
        training_free.append(free[keep].cpu())
    if not features:
        empty = torch.zeros(0)
        return empty.reshape(0, 0), empty, empty
    return torch.cat(features), torch.cat(errors), torch.cat(training_free)


def _to(batch: Any, device: torch.device | str) -> Any:
    if isinstance(batch, torch.Tensor):
        return batch.to(device)
    if isinstance(batch, Mapping):
        return {k: _to(v, device) for k, v in batch.items()}
    return batch


def fit_head(head, features: torch.Tensor, errors: torch.Tensor, steps: int = 3000, batch_size: int = 8192,
             lr: float = 3e-3, seed: int = 0) -> dict[str, float]:
    """Fit ``head`` (a :class:`LearnedConfidence`) in place to the median of log(1 + error %): L1 loss, Adam at
    ``lr`` with a cosine decay, ``steps`` batches of ``batch_size`` rows drawn with ``seed``; its standardisation
    is the rows' mean and spread. Returns the first and last batches' losses and the loss over all rows."""
    if len(features) == 0:
        raise ValueError("no pixels to fit the confidence head to")
    target = target_log_error(errors.float())
    generator = torch.Generator().manual_seed(seed)
    with torch.no_grad(), torch.random.fork_rng():
        head.feature_mean.copy_(features.mean(0))
        head.feature_std.copy_(features.std(0).clamp_min(1e-6))
        torch.manual_seed(seed)
        for layer in head.mlp:
            if hasattr(layer, "reset_parameters"):
                layer.reset_parameters()
    head.mlp.requires_grad_(True)
    optimizer = torch.optim.Adam(head.mlp.parameters(), lr=lr)
    schedule = torch.optim.lr_scheduler.CosineAnnealingLR(optimizer, steps)
    losses = []
    with torch.enable_grad():
        for _ in range(steps):
            rows = torch.randint(len(features), (batch_size,), generator=generator)
            loss = (head.log_error(features[rows]) - target[rows]).abs().mean()
            optimizer.zero_grad()
            loss.backward()
            optimizer.step()
            schedule.step()
            losses.append(float(loss.detach()))
    head.mlp.requires_grad_(False)
    with torch.no_grad():
        overall = float((head.log_error(features) - target).abs().mean())
        head.fitted.fill_(True)
    return {"first_loss": round(losses[0], 4), "last_loss": round(losses[-1], 4), "loss": round(overall, 4)}


def head_reference(emitted: Mapping[int, torch.Tensor], training_free: Mapping[int, torch.Tensor]) -> tuple[int, float]:
    """(views, threshold): the reference a head's fusion thresholds are calibrated from (:func:`fusion_record`). At the
    reference view count of :data:`RANKING_REFERENCE` (else the most views given), the head's confidence quantile
    that keeps the share of pixels the training-free confidence keeps above the reference threshold: the head
    changes which pixels fusion keeps, not how many. ``emitted`` and ``training_free``: {V: 1-D values of the same
    pixels}."""
    views = RANKING_REFERENCE[0] if RANKING_REFERENCE[0] in emitted else max(emitted)
    kept = float((training_free[views] > RANKING_REFERENCE[1]).double().mean())
    return views, round(float(torch.quantile(emitted[views].float(), 1.0 - kept)), 4)


def fusion_record(values_by_views: Mapping[int, Any], scenes: Sequence[str], clearance: float,
                  reference: tuple[int, float] | None = None, kept_as: str | None = None) -> dict[str, Any]:
    """What a checkpoint's record keeps as ``fusion``: :func:`calibrate`'s thresholds and kept share, and how they
    were calibrated (scenes, clearance, reference, the median confidence per view count; ``kept_as``: what the
    reference threshold's share was matched to, where it was)."""
    views, threshold = reference or RANKING_REFERENCE
    calibration = {"scenes": f"{scenes[0]}..{scenes[-1]}", "camera_clearance": clearance,
                   "reference": {"views": views, "threshold": threshold, **({"kept_as": kept_as} if kept_as else {})},
                   "medians": {str(v): round(float(values_by_views[v].median()), 4) for v in sorted(values_by_views)}}
    return {"confidence": "ranking", **calibrate(values_by_views, (views, threshold)), "calibration": calibration}


def calibrate(values_by_views: Mapping[int, Any], reference: tuple[int, float] | None = None) -> dict[str, Any]:
    """{"thresholds": {"V": t}, "kept": share (0-1)}: per view count V the threshold above which the share of pixels
    lies that the reference threshold keeps at the reference views (``reference`` (views, threshold); None:
    ``RANKING_REFERENCE``); ``values_by_views`` {V: 1-D tensor}."""
    reference_views, reference_threshold = reference or RANKING_REFERENCE

    kept = float((values_by_views[reference_views] > reference_threshold).double().mean())
    thresholds = {str(reference_views): reference_threshold}
    for views, values in sorted(values_by_views.items()):
        if views != reference_views:
            thresholds[str(views)] = round(float(torch.quantile(values.float(), 1.0 - kept)), 4)
    return {"thresholds": dict(sorted(thresholds.items(), key=lambda item: int(item[0]))), "kept": round(kept, 4)}


def name_head(record: dict[str, Any], fit: Mapping[str, Any], fusion: Mapping[str, Any] | None) -> None:
    """Edit a network ``record`` in place to say that its network emits a fitted head's confidence:
    ``network.net.ranking_confidence`` = "learned_head", the fit in ``confidence_head``, ``fusion`` (None: none)."""
    record.pop("fusion", None)
    record["network"]["net"]["ranking_confidence"] = LEARNED_HEAD
    record["confidence_head"] = dict(fit)
    if fusion is not None:
        record["fusion"] = dict(fusion)


def with_head(checkpoint: Mapping[str, Any], head, fit: Mapping[str, Any],
              fusion: Mapping[str, Any] | None) -> dict[str, Any]:
    """A copy of the native ``checkpoint`` whose network emits ``head``'s confidence: its weights under
    ``net.confidence_head.``, ``network.net.ranking_confidence`` = "learned_head", the fit in
    ``record["confidence_head"]``, ``fusion`` (None: none) in ``record["fusion"]`` (the network in
    ``hyper_parameters`` too; :func:`name_head`), the content digest renewed."""
    state = {k: v for k, v in checkpoint["state_dict"].items() if not k.startswith("net.confidence_head.")}
    state.update({f"net.confidence_head.{k}": v.detach().cpu().clone() for k, v in head.state_dict().items()})
    record = copy.deepcopy(dict(checkpoint[RECORD_KEY]))
    name_head(record, fit, fusion)
    fitted = {**checkpoint, "state_dict": state, RECORD_KEY: record}
    if isinstance(checkpoint.get("hyper_parameters"), Mapping) and "network" in checkpoint["hyper_parameters"]:
        # what MVSMambaModule.load_from_checkpoint builds the network from
        fitted["hyper_parameters"] = {**checkpoint["hyper_parameters"], "network": copy.deepcopy(record["network"])}
    return stamp(fitted)


__all__ = ["calibrate", "collect", "fit_head", "fusion_record", "head_reference", "name_head", "with_head"]
