"""The prediction folder: what an evaluation writes per scan (``mvsmamba.training.callbacks.PredictionWriter``) and
fusion reads (:mod:`mvsmamba.fusion.scan`), its file names, writing and reading in one place.

Layout of a scan folder (``scan_dir``)::

    depth_est/{ref:08d}.pfm          float32 (H, W) depth in scene units (mm on DTU); .png: colour map with a bar
    depth_est/{ref:08d}.json         the view's record: the producer's id and, with ground truth, its error sums;
                                     written last, so a view is complete exactly when its record names the producer
    confidence/{ref:08d}.pfm         final-stage confidence (H, W); {ref:08d}_stage1..3.pfm the earlier stages at
                                     full size (Tanks' "stage_product"); .png: the final stage as a picture
    confidence/{ref:08d}_ranking.pfm the network's ranking confidence (H, W), for "ranking"
    cams/{ref:08d}_cam.txt           MVSNet camera, K at the depth map's resolution
    images/{ref:08d}.jpg             the network-size input image (the points' colours)
    pair.txt                         MVSNet pair file: the references written, each with its sources written too
    views.json                       optional: {view id: file stem} where views are named after their photos
                                     (``depth_est/IMG_5.pfm``, ``cams/IMG_5_cam.txt``, ...); absent: ``{ref:08d}``

Beside the scan folders, ``producer.json`` describes what produced the maps (weights, network, data options): a
rerun reuses views only of the same producer (:func:`claim_output_dir`). Every file is written atomically.
"""
from __future__ import annotations

import hashlib
import json
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from mvsmamba.data.io import (Camera, MVSDataError, read_cam_file, read_image, read_pfm, write_cam_file, write_image,
                              write_pair_file, write_pfm)
from mvsmamba.utils.atomic import atomic_path

PathLike = str | Path

#: confidence kind -> file suffixes multiplied together
CONFIDENCE_FILES = {
    "final": ("",),
    "stage_product": ("_stage1", "_stage2", "_stage3", ""),
    "ranking": ("_ranking",),  # the network's ranking confidence (mvsmamba.models.confidence), photo data sets'
}
#: the four stages' confidence files, coarsest first (the last stage's has no suffix)
STAGE_SUFFIXES = CONFIDENCE_FILES["stage_product"]
VIEW_STEMS_FILE = "views.json"
PRODUCER_FILE = "producer.json"
PAIR_FILE = "pair.txt"
#: the files fusion reads of every view (``view_paths`` keys); the pictures are ``depth_png`` and ``confidence_png``
FUSION_FILES = ("depth", "confidence", "ranking_confidence", "cam", "image")
_STEMS_CACHE: dict[Path, tuple[int, dict[int, str]]] = {}


# ------------------------------------------------------------------------------------------------ names

def view_stems(scan_dir: PathLike) -> dict[int, str]:
    """{view id: file stem} of a prediction folder whose views are named after photos ({} without views.json)."""
    path = Path(scan_dir) / VIEW_STEMS_FILE
    try:
        stamp = path.stat().st_mtime_ns
    except OSError:
        return {}
    cached = _STEMS_CACHE.get(path)
    if cached is None or cached[0] != stamp:
        try:
            stems = {int(k): str(v) for k, v in json.loads(path.read_text()).items()}
        except (OSError, ValueError, AttributeError) as error:
            raise MVSDataError(f"{path}: unreadable view names ({error})") from None
        cached = _STEMS_CACHE[path] = (stamp, stems)
    return cached[1]


def write_view_stems(scan_dir: PathLike, stems: Mapping[int, str]) -> None:
    """Add ``stems`` ({view id: file stem}) to the folder's views.json (earlier ids kept)."""
    merged = {**view_stems(scan_dir), **{int(k): str(v) for k, v in stems.items()}}
    _write_json(Path(scan_dir) / VIEW_STEMS_FILE, {str(k): v for k, v in sorted(merged.items())})


def view_stem(scan_dir: PathLike, view: int) -> str:
    """The file stem of view ``view``: its photo's stem where views.json names it, else ``{view:08d}``."""
    return view_stems(scan_dir).get(int(view), f"{int(view):08d}")


def view_paths(scan_dir: PathLike, view: int) -> dict[str, Path]:
    """The files of view ``view`` in a prediction folder (layout above; ``*_png`` are the pictures beside the maps,
    ``confidence`` the final stage's, other stages by :func:`confidence_path`)."""
    scan_dir = Path(scan_dir)
    name = view_stem(scan_dir, view)
    return {"depth": scan_dir / "depth_est" / f"{name}.pfm", "depth_png": scan_dir / "depth_est" / f"{name}.png",
            "confidence": confidence_path(scan_dir, view), "confidence_png": scan_dir / "confidence" / f"{name}.png",
            "ranking_confidence": confidence_path(scan_dir, view, "_ranking"),
            "cam": scan_dir / "cams" / f"{name}_cam.txt", "image": scan_dir / "images" / f"{name}.jpg"}


def confidence_path(scan_dir: PathLike, view: int, suffix: str = "") -> Path:
    """``confidence/{stem}{suffix}.pfm``: suffix "" for the final stage, "_stage1".."_stage3" for the others."""
    return Path(scan_dir) / "confidence" / f"{view_stem(scan_dir, view)}{suffix}.pfm"


def record_path(scan_dir: PathLike, ref: int) -> Path:
    """The view's record, ``depth_est/{stem}.json``."""
    return Path(scan_dir) / "depth_est" / f"{view_stem(scan_dir, ref)}.json"


# ------------------------------------------------------------------------------------------------ writing

def _write_json(path: Path, value: Any) -> None:
    with atomic_path(path) as tmp:
        tmp.write_text(json.dumps(value, indent=1))


def write_view(scan_dir: PathLike, ref: int, depth: np.ndarray, stage_confidences: Iterable[np.ndarray],
               camera: Camera, image: np.ndarray, ranking: np.ndarray | None = None) -> dict[str, Path]:
    """The maps of view ``ref``: depth (H, W), the four stages' confidences (coarsest first, each (H, W)), the
    camera (K at the depth's resolution), the input image (H, W, 3) in [0, 1], and the ranking confidence (H, W)
    where the network emits one. The record (:func:`write_view_record`) comes after. Returns the view's paths."""
    paths = view_paths(scan_dir, ref)
    write_pfm(paths["depth"], depth)
    for suffix, confidence in zip(STAGE_SUFFIXES, stage_confidences):
        write_pfm(confidence_path(scan_dir, ref, suffix), confidence)
    if ranking is not None:
        write_pfm(paths["ranking_confidence"], ranking)
    write_cam_file(paths["cam"], camera)
    write_image(paths["image"], image)
    return paths


def write_view_record(scan_dir: PathLike, ref: int, producer: str, sums: Any = None) -> None:
    """The view's record, last of its files: the producer's id and the depth-error sums (None without ground
    truth)."""
    _write_json(record_path(scan_dir, ref), {"producer": producer, "sums": sums})


def producer_id(producer: Mapping[str, Any]) -> str:
    """16 hex digits of a producer's description (its JSON, keys sorted)."""
    return hashlib.sha256(json.dumps(producer, sort_keys=True, default=str).encode()).hexdigest()[:16]


def claim_output_dir(output_dir: Path, producer: Mapping[str, Any], overwrite: bool) -> str:
    """Make ``output_dir`` this producer's: an empty folder, one of the same producer (its views are reused), or
    any folder with ``overwrite`` (its views are redone). Returns the producer's id; raises MVSDataError for a
    folder of another producer."""
    ident = producer_id(producer)
    path = output_dir / PRODUCER_FILE
    # a record no view names (an evaluation that failed before its first view) holds nothing to mix: replaced
    if path.is_file() and not overwrite and _has_views(output_dir):
        try:
            theirs = json.loads(path.read_text())
        except ValueError:
            theirs = None
        if isinstance(theirs, Mapping) and theirs.get("id") == ident:
            return ident
        if isinstance(theirs, Mapping):
            changed = sorted(k for k in set(producer) | set(theirs.get("producer", {}))
                             if producer.get(k) != theirs.get("producer", {}).get(k))
            why = f"another producer (differs in: {', '.join(changed)})"
        else:
            why = f"an unreadable {PRODUCER_FILE}"
        raise MVSDataError(f"{output_dir} holds predictions of {why}; reusing them would mix runs. Use another "
                           "eval.output_dir, or eval.overwrite=true to redo every view there")
    if not path.is_file() and not overwrite and any(output_dir.glob("*/depth_est/*.pfm")):
        raise MVSDataError(f"{output_dir} holds depth maps that record no producer (an older version or another "
                           "tool); use another eval.output_dir, or eval.overwrite=true to redo every view there")
    _write_json(path, {"id": ident, "producer": dict(producer)})
    return ident


def _has_views(output_dir: Path) -> bool:
    """Whether any scan folder of ``output_dir`` holds a written view (its record)."""
    return any(output_dir.glob("*/depth_est/*.json"))


def write_scan_pairs(scan_dir: Path, pairs: list[tuple[int, list[tuple[int, float]]]],
                     producer: str | None = None) -> Path:
    """pair.txt of a prediction folder: the references written (by this run or earlier runs of the same producer),
    each with its sources that were written too."""
    done = {ref for ref, _ in pairs if is_written(scan_dir, ref, producer)}
    kept = [(ref, [(s, score) for s, score in sources if s in done]) for ref, sources in pairs if ref in done]
    path = scan_dir / PAIR_FILE
    write_pair_file(path, kept)
    return path


# ------------------------------------------------------------------------------------------------ reading

def read_view_record(scan_dir: PathLike, ref: int) -> dict | None:
    """The view's record, or None where it is missing or unreadable."""
    try:
        return json.loads(record_path(scan_dir, ref).read_text())
    except (OSError, ValueError):
        return None


def is_written(scan_dir: PathLike, ref: int, producer: str | None = None, png: bool = False) -> bool:
    """Whether view ``ref`` is complete: the files fusion needs (and the PNGs when ``png``), and, given
    ``producer``, a record naming that producer."""
    paths = view_paths(scan_dir, ref)
    needed = FUSION_FILES + (("depth_png", "confidence_png") if png else ())
    if not all(paths[k].is_file() for k in needed):
        return False
    if producer is None:
        return True
    record = read_view_record(scan_dir, ref)
    return record is not None and record.get("producer") == producer


def views_records(output_dir: Path, keys: Iterable[tuple[str, int]],
                  producer: str) -> tuple[list[dict], list[tuple[str, int]]]:
    """The records of the views ``keys`` ((scan, ref), in that order) that ``producer`` wrote, and the keys of the
    others."""
    records, missing = [], []
    for scan, ref in keys:
        record = read_view_record(output_dir / scan, ref)
        if record is None or record.get("producer") != producer:
            missing.append((scan, ref))
        else:
            records.append(record)
    return records, missing


def depth_shape(scan_dir: PathLike, view: int) -> tuple[int, int]:
    """(H, W) of view ``view``'s depth map, from its PFM header alone."""
    with view_paths(scan_dir, view)["depth"].open("rb") as stream:
        stream.readline()
        width, height = (int(v) for v in stream.readline().split())
    return height, width


def _resized(array: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    if array.shape[:2] == shape:
        return array
    return cv2.resize(array, (shape[1], shape[0]), interpolation=cv2.INTER_LINEAR)


def read_view(scan_dir: PathLike, view: int, confidence: str = "final"
              ) -> tuple[np.ndarray, np.ndarray, Camera, np.ndarray]:
    """View ``view`` as (depth (H, W) float32 with non-finite values as 0: no surface, confidence (H, W): the
    product of the ``confidence`` kind's files (:data:`CONFIDENCE_FILES`), camera, image (H, W, 3) uint8); the
    confidence and image are resized to the depth map where they differ."""
    if confidence not in CONFIDENCE_FILES:
        raise ValueError(f"confidence must be one of {sorted(CONFIDENCE_FILES)}, got {confidence!r}")
    paths = view_paths(scan_dir, view)
    depth = read_pfm(paths["depth"])
    if depth.ndim != 2:
        raise MVSDataError(f"{paths['depth']}: expected a one-channel depth map")
    conf = np.ones_like(depth)
    for suffix in CONFIDENCE_FILES[confidence]:
        conf = conf * _resized(read_pfm(confidence_path(scan_dir, view, suffix)), depth.shape)
    camera = read_cam_file(paths["cam"])
    image = _resized(read_image(paths["image"]), depth.shape)
    image8 = np.clip(np.rint(image * 255.0), 0, 255).astype(np.uint8)  # a quarter of the float memory
    return np.nan_to_num(depth, nan=0.0, posinf=0.0, neginf=0.0), conf, camera, image8
