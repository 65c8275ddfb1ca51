"""DTU point-cloud evaluation: a Python reproduction of the official MATLAB protocol (distances in mm).

Ground truth in the official "SampleSet/MVS Data" folder: ``Points/stl/stl{scan:03d}_total.ply``,
``ObsMask/ObsMask{scan}_10.mat`` (``ObsMask`` boolean grid, ``BB`` (2, 3) its bounding box, ``Res`` its cell size)
and ``ObsMask/Plane{scan}.mat`` (``P`` (4,), positive above the table).

Steps: greedy 0.2 mm reduction of the prediction in a seeded random order; accuracy = mean distance from the
predicted points inside the observation mask (cell round((p - BB_min) / Res)) to the stl points; completeness =
mean distance from the stl points above the plane to the predicted points inside BB_min - 60 ... BB_max + 120;
distances >= 20 mm are discarded on both sides; overall = (acc + comp) / 2.

Command line: ``mvsmamba-dtu --pred-dir out/ --dataset-dir "SampleSet/MVS Data" --scans 1 4 9`` (:mod:`mvsmamba.tools.dtu`)
"""

from __future__ import annotations

import csv
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import scipy.io

from mvsmamba.data.io import MVSDataError
from mvsmamba.evaluation.pointcloud import greedy_downsample, nearest_distances
from mvsmamba.fusion.ply import read_ply, read_sidecar

__all__ = ["DTUGroundTruth", "scan_number", "ground_truth_paths", "load_ground_truth", "evaluate_points",
           "evaluate_scan", "evaluate_scans", "find_prediction", "main"]

PathLike = str | Path
DOWNSAMPLE_MM = 0.2
MAX_DIST_MM = 20.0
# completeness looks for predicted points in BB_min - 60 ... BB_max + 120 (mm), as the official script does
PATCH_BELOW_MM, PATCH_ABOVE_MM = 60.0, 120.0
# file names tried in a prediction folder, in order
PREDICTION_NAMES = ("mvsnet{scan:03d}_l3.ply", "scan{scan}.ply", "scan{scan:03d}.ply", "scan{scan}/fused.ply",
                    "{scan:03d}.ply")


@dataclass
class DTUGroundTruth:
    """``points`` (M, 3) stl points in mm, ``obs_mask`` (X, Y, Z) bool, ``bb`` (2, 3) mm, ``res`` mm per cell,
    ``plane`` (4,) with plane @ [x, y, z, 1] > 0 above the table."""

    points: np.ndarray
    obs_mask: np.ndarray
    bb: np.ndarray
    res: float
    plane: np.ndarray


def scan_number(scan: int | str) -> int:
    """1, "1", "scan1" or "scan001" -> 1."""
    text = str(scan).strip()
    digits = text[4:] if text.lower().startswith("scan") else text
    if not digits.isdigit():
        raise ValueError(f"a DTU scan is a number or 'scanN', got {scan!r}")
    return int(digits)


def ground_truth_paths(dataset_dir: PathLike, scan: int | str) -> dict[str, Path]:
    """The three official files of ``scan``: keys ``stl``, ``obs_mask``, ``plane``."""
    n, root = scan_number(scan), Path(dataset_dir)
    return {"stl": root / "Points" / "stl" / f"stl{n:03d}_total.ply",
            "obs_mask": root / "ObsMask" / f"ObsMask{n}_10.mat",
            "plane": root / "ObsMask" / f"Plane{n}.mat"}


def _loadmat(path: Path, variables: Sequence[str]) -> dict[str, np.ndarray]:
    if not path.is_file():
        raise FileNotFoundError(f"{path}: DTU evaluation file not found")
    try:
        mat = scipy.io.loadmat(str(path))
    except Exception as err:  # scipy raises several types for a damaged file
        raise MVSDataError(f"{path}: cannot read MATLAB file: {err}") from None
    missing = [v for v in variables if v not in mat]
    if missing:
        raise MVSDataError(f"{path}: no variable {', '.join(missing)} (has {', '.join(k for k in mat if k[0] != '_')})")
    return {v: mat[v] for v in variables}


def load_ground_truth(dataset_dir: PathLike, scan: int | str) -> DTUGroundTruth:
    """Read the stl points, observation mask and plane of ``scan`` from the official folder."""
    paths = ground_truth_paths(dataset_dir, scan)
    obs = _loadmat(paths["obs_mask"], ("ObsMask", "BB", "Res"))
    plane = _loadmat(paths["plane"], ("P",))["P"].astype(np.float64).reshape(-1)
    bb = obs["BB"].astype(np.float64)
    if bb.shape != (2, 3) or plane.shape != (4,) or obs["ObsMask"].ndim != 3:
        raise MVSDataError(f"{paths['obs_mask']}: expected BB (2, 3), a 3-D ObsMask and P (4,) in "
                           f"{paths['plane'].name}, got {bb.shape}, {obs['ObsMask'].shape}, {plane.shape}")
    points = _finite_points(read_ply(paths["stl"]).points, paths["stl"], "ground-truth")
    if not (np.isfinite(bb).all() and np.isfinite(plane).all()):
        raise MVSDataError(f"{paths['obs_mask']} or {paths['plane'].name}: BB or P holds NaN/inf")
    return DTUGroundTruth(points, obs["ObsMask"].astype(bool), bb, float(np.asarray(obs["Res"]).reshape(-1)[0]), plane)


def _finite_points(points: np.ndarray, path: Path, what: str) -> np.ndarray:
    """``points`` (N, 3), or an MVSDataError naming ``path`` when there are none or some are NaN/inf."""
    if len(points) == 0:
        raise MVSDataError(f"{path}: the {what} cloud holds no points" +
                           (" (a fusion that kept nothing?)" if what == "predicted" else ""))
    bad = ~np.isfinite(points).all(axis=1)
    if bad.any():
        raise MVSDataError(f"{path}: the {what} cloud holds {int(bad.sum())} points with NaN/inf coordinates "
                           f"(the first is point {int(np.argmax(bad))})")
    return points


def _in_observation_mask(points: np.ndarray, gt: DTUGroundTruth) -> np.ndarray:
    # MATLAB: round((p - BB_min) / Res + 1) 1-based, half away from zero, i.e. floor(x + 0.5) 0-based here
    cells = np.floor((points - gt.bb[0]) / gt.res + 0.5).astype(np.int64)
    inside = np.all((cells >= 0) & (cells < np.array(gt.obs_mask.shape)), axis=1)
    used = np.zeros(len(points), dtype=bool)
    c = cells[inside]
    used[inside] = gt.obs_mask[c[:, 0], c[:, 1], c[:, 2]]
    return used


def evaluate_points(points: np.ndarray, gt: DTUGroundTruth, seed: int = 0, downsample_mm: float = DOWNSAMPLE_MM,
                    max_dist_mm: float = MAX_DIST_MM) -> dict:
    """Accuracy, completeness, overall (mm) of predicted ``points`` (N, 3) against ``gt``, plus point counts."""
    points = np.asarray(points, dtype=np.float64)
    reduced = points[greedy_downsample(points, downsample_mm, seed)] if downsample_mm > 0 else points
    patch = np.all((reduced >= gt.bb[0] - PATCH_BELOW_MM) & (reduced < gt.bb[1] + PATCH_ABOVE_MM), axis=1)
    near = reduced[patch]
    observed = near[_in_observation_mask(near, gt)]
    to_stl = nearest_distances(observed, gt.points)
    stl_above = gt.points[np.einsum("nj,j->n", gt.points, gt.plane[:3]) + gt.plane[3] > 0]
    to_pred = nearest_distances(stl_above, near)
    to_stl, to_pred = to_stl[to_stl < max_dist_mm], to_pred[to_pred < max_dist_mm]
    acc = float(to_stl.mean()) if len(to_stl) else float("nan")
    comp = float(to_pred.mean()) if len(to_pred) else float("nan")
    return {"acc": acc, "comp": comp, "overall": (acc + comp) / 2, "points": int(len(points)),
            "points_downsampled": int(len(reduced)), "points_observed": int(len(observed)),
            "stl_above_plane": int(len(stl_above))}


def evaluate_scan(pred_ply: PathLike, dataset_dir: PathLike, scan: int | str, seed: int = 0) -> dict:
    """Evaluate ``pred_ply`` against DTU ``scan`` (int or 'scanN') of the official ``dataset_dir`` ("SampleSet/MVS
    Data"): ``acc``, ``comp``, ``overall`` in mm, point counts, ``fusion`` (from the PLY's sidecar, or None)."""
    start = time.perf_counter()
    gt = load_ground_truth(dataset_dir, scan)
    result = evaluate_points(_finite_points(read_ply(pred_ply).points, Path(pred_ply), "predicted"), gt, seed)
    sidecar = read_sidecar(pred_ply)
    result.update(scan=scan_number(scan), ply=str(pred_ply), fusion=sidecar.get("fusion") if sidecar else None,
                  seconds=round(time.perf_counter() - start, 3))
    return result


def find_prediction(pred: PathLike, scan: int | str) -> Path:
    """The PLY of ``scan``: ``pred`` is a pattern with ``{scan}`` (e.g. "out/mvsnet{scan:03d}_l3.ply") or a folder
    holding one of :data:`PREDICTION_NAMES`."""
    n = scan_number(scan)
    if "{" in str(pred):
        path = Path(str(pred).format(scan=n))
        if not path.is_file():
            raise FileNotFoundError(f"{path}: prediction of scan {n} not found")
        return path
    tried = [Path(pred) / name.format(scan=n) for name in PREDICTION_NAMES]
    found = next((p for p in tried if p.is_file()), None)
    if found is None:
        raise FileNotFoundError(f"{pred}: no prediction of scan {n} (tried {', '.join(p.name for p in tried)})")
    return found


def _fusion_label(fusion: dict | None) -> str:
    if not fusion:
        return "unknown"
    ordered = {"method": fusion.get("method"), **fusion}  # method first, whatever the sidecar's key order
    return " ".join(f"{k}={v}" for k, v in ordered.items() if v is not None)


def markdown_table(rows: list[dict]) -> str:
    lines = ["| scan | acc (mm) | comp (mm) | overall (mm) | points | fusion |", "|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['scan']} | {r['acc']:.4f} | {r['comp']:.4f} | {r['overall']:.4f} | {r['points']} | "
                     f"{r['fusion']} |")
    return "\n".join(lines) + "\n"


def evaluate_scans(pred: PathLike, dataset_dir: PathLike, scans: Sequence[int | str],
                   output: PathLike | None = None, seed: int = 0) -> list[dict]:
    """Evaluate every scan (see :func:`find_prediction` for ``pred``); rows per scan plus a "mean" row, written
    to ``output`` (default ``{pred folder}/dtu_eval.csv``) and the same table as markdown next to it (``.md``)."""
    rows = []
    for scan in scans:
        r = evaluate_scan(find_prediction(pred, scan), dataset_dir, scan, seed)
        rows.append({"scan": f"scan{r['scan']}", "acc": r["acc"], "comp": r["comp"], "overall": r["overall"],
                     "points": r["points"], "seconds": r["seconds"], "fusion": _fusion_label(r["fusion"]),
                     "ply": r["ply"]})
    if rows:
        mean = {k: float(np.mean([r[k] for r in rows])) for k in ("acc", "comp", "overall")}
        labels = {r["fusion"] for r in rows}
        rows.append({"scan": "mean", **mean, "points": int(sum(r["points"] for r in rows)),
                     "seconds": round(sum(r["seconds"] for r in rows), 3),
                     "fusion": labels.pop() if len(labels) == 1 else "mixed", "ply": ""})
    folder = Path(str(pred)).parent if "{" in str(pred) else Path(pred)
    output = Path(output) if output is not None else folder / "dtu_eval.csv"
    output.parent.mkdir(parents=True, exist_ok=True)
    with output.open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=["scan", "acc", "comp", "overall", "points", "seconds", "fusion", "ply"])
        writer.writeheader()
        writer.writerows(rows)
    output.with_suffix(".md").write_text(markdown_table(rows))
    return rows
