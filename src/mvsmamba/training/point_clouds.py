"""Evaluation's point clouds: every scan's prediction folder fused into ``points/<scan>.ply`` with the configured
fusion, and their DTU / Tanks-and-Temples scores where the ground truth is given."""
from __future__ import annotations

import logging
from pathlib import Path
from typing import Any

import hydra
import torch
from omegaconf import DictConfig, open_dict
from rich.progress import track

from mvsmamba.checkpoints.records import fusion_threshold
from mvsmamba.data.io import read_pair_file
from mvsmamba.data.predictions import PAIR_FILE
from mvsmamba.evaluation.dtu import evaluate_scans
from mvsmamba.evaluation.tanks import evaluate_scene
from mvsmamba.fusion import fuse_scan
from mvsmamba.fusion.consistency import ConsistencyFusion
from mvsmamba.models.confidence import RANKING_REFERENCE

log = logging.getLogger(__name__)


#: the value of ``fusion.confidence_threshold`` that asks for the checkpoint's own threshold at the run's view count
FROM_CHECKPOINT = "checkpoint"


def checkpoint_threshold(record: dict | None, views: int, origin: str | None) -> dict:
    """{"threshold", "views", "from"}: the threshold the checkpoint's record holds for ``views``
    (:func:`~mvsmamba.checkpoints.records.fusion_threshold`), else the reference, 0.5 (chosen at 5 views), with a
    line saying so."""
    found = fusion_threshold(record, views)
    if found is not None:
        threshold, calibrated = found
        log.info("fusion: ranking confidence above %.3g for %d views, from %s's record", threshold, views, origin)
        return {"threshold": threshold, "views": views, "from": f"{origin} (calibrated at {calibrated} views)"}
    reference_views, threshold = RANKING_REFERENCE
    log.warning("fusion: %s records no fusion thresholds; confidence above %.2g, chosen at %d views (at %d views "
                "it may keep too little: `mvsmamba-fusion-thresholds <checkpoint> --write` calibrates them, or "
                "give fusion.confidence_threshold=...)", origin or "the network", threshold, reference_views, views)
    return {"threshold": threshold, "views": views, "from": f"the reference ({reference_views} views)"}


def resolve_fusion_threshold(cfg: DictConfig, record: dict | None, origin: str | None) -> dict | None:
    """Put the number into ``fusion.confidence_threshold: checkpoint`` (the photo fusions):
    :func:`checkpoint_threshold` at the evaluation's view count. Returns what was chosen and from where, for
    results.json; None where the fusion names its own number."""
    if cfg.get("fusion") is None or cfg.fusion.get("confidence_threshold") != FROM_CHECKPOINT:
        return None
    chosen = checkpoint_threshold(record, int(cfg.data.get("eval_n_views") or cfg.data.get("n_views")), origin)
    with open_dict(cfg):
        cfg.fusion.confidence_threshold = chosen["threshold"]
    return chosen


def _fusion_for(cfg: DictConfig, scan: str) -> Any:
    """The configured fusion; a per-scene config (``scene: auto``, Tanks) takes the scan's folder name."""
    node = cfg.fusion
    if node.get("scene") == "auto":
        return hydra.utils.instantiate(node, scene=Path(scan).name)
    return hydra.utils.instantiate(node)


def empty_fusion_hint(fusion: Any, pair_file: Path) -> str:
    """What to change when a fusion kept no point: the setting of the fewest agreeing sources (``fusion.min_sources``)
    where no view has that many sources (a handful of photos), else the confidence threshold."""
    rule = fusion.fewest_sources() if isinstance(fusion, ConsistencyFusion) else None
    most = max((len(sources) for _, sources in read_pair_file(pair_file)), default=0) if pair_file.is_file() else None
    if rule is not None and most is not None and most < rule[1]:
        setting, needed = rule
        return (f"no view has more than {most} sources, fewer than fusion.{setting}={needed}: pass "
                f"fusion.{setting}={most} (or fewer)")
    return "lower fusion.confidence_threshold, or check the predictions"


def fuse_predictions(cfg: DictConfig, predictions: Path, points: Path, scans: list[str]) -> dict[str, dict]:
    """Fuse every scan's prediction folder into ``points/{scan}.ply`` (+ ``.json`` sidecar with the settings). A
    scan whose fusion keeps no point leaves no PLY: its record says so (``points`` 0, ``ply`` None)."""
    device = "cuda" if torch.cuda.is_available() else "cpu"
    records = {}
    for scan in track(scans, description="fusing scans", disable=len(scans) < 2):
        fusion = _fusion_for(cfg, scan)
        ply = points / f"{scan}.ply"
        record = fuse_scan(predictions / scan, fusion, ply, device=device)
        if record["points"] == 0:
            for path in (ply, ply.with_suffix(".json")):  # an empty cloud must not look like a result
                path.unlink(missing_ok=True)
            record = {**record, "ply": None}
            log.warning("fusion of %s kept no point: %s removed everything (%s); no PLY written", scan,
                        fusion.settings(), empty_fusion_hint(fusion, predictions / scan / PAIR_FILE))
        else:
            log.info("%s: %s points (%s fusion)", scan, f"{record['points']:,}", fusion.method)
        records[scan] = record
    return records


def point_cloud_metrics(cfg: DictConfig, points: Path, scans: list[str]) -> dict[str, dict]:
    """DTU accuracy/completeness (mm) when ``eval.dtu_gt_dir`` is set, Tanks-and-Temples P/R/F (%) when
    ``eval.tanks_gt_dir`` is; per scan and mean, each with the fusion settings that produced it."""
    results: dict[str, dict] = {}
    if not scans:
        return results
    if cfg.eval.get("dtu_gt_dir"):
        rows = evaluate_scans(points, cfg.eval.dtu_gt_dir, scans,
                              output=points / "dtu_eval.csv")
        results["dtu"] = {r["scan"]: {k: r[k] for k in ("acc", "comp", "overall", "points", "fusion")} for r in rows}
    if cfg.eval.get("tanks_gt_dir"):
        results["tanks"] = {scan: {k: v for k, v in evaluate_scene(points / f"{scan}.ply", cfg.eval.tanks_gt_dir,
                                                                  Path(scan).name).items()
                                   if k in ("precision", "recall", "fscore", "tau", "fusion")} for scan in scans}
    return results
