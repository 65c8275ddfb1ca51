"""Tanks-and-Temples local evaluation of the training scenes (the official python_toolbox's protocol, no open3d).

Ground truth folder per scene (``gt_dir`` or ``gt_dir/{scene}``): ``{scene}.ply`` (GT points), ``{scene}.json``
(crop volume in open3d's SelectionPolygonVolume format: ``orthogonal_axis``, ``axis_min``, ``axis_max``,
``bounding_polygon``), ``{scene}_trans.txt`` (4x4 alignment of the COLMAP frame, i.e. of clouds fused with the
provided cameras, to the GT frame).

Steps: transform the prediction by ``_trans.txt``; refine with point-to-point ICP with scale (three rounds at
decreasing thresholds, on cropped and voxel-downsampled copies, as the toolbox does; optional); crop both clouds; voxel
downsample at tau / 2; precision = % of predicted points within tau of the GT, recall = % of GT points within tau
of the prediction; F = 2 P R / (P + R). tau per scene in :data:`TAU` (scene units, metres).

CLI: ``python -m mvsmamba.evaluation.tanks --pred Barn.ply --gt-dir trainingdata --scene Barn``
"""

from __future__ import annotations

import argparse
import json
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

from mvsmamba.data.io import MVSDataError
from mvsmamba.evaluation.pointcloud import nearest_distances, voxel_downsample
from mvsmamba.fusion.ply import read_ply, read_sidecar

__all__ = ["TAU", "CropVolume", "read_crop", "read_alignment", "icp_point_to_point", "refine_alignment",
           "precision_recall", "evaluate_scene", "main"]

PathLike = str | Path

TAU = {"Barn": 0.01, "Caterpillar": 0.005, "Church": 0.025, "Courthouse": 0.025, "Ignatius": 0.003,
       "Meetingroom": 0.01, "Truck": 0.005}
# ICP rounds of the toolbox: (voxel size, correspondence threshold) in units of tau; None = no downsampling
ICP_ROUNDS = ((1.0, 80.0), (0.5, 20.0), (None, 2.0))
_AXES = {"X": 0, "Y": 1, "Z": 2}


@dataclass
class CropVolume:
    """Prism: ``polygon`` (K, 2) in the two axes other than ``axis`` (0, 1 or 2), between ``axis_min`` and
    ``axis_max`` along ``axis``."""

    axis: int
    axis_min: float
    axis_max: float
    polygon: np.ndarray

    def contains(self, points: np.ndarray) -> np.ndarray:
        """Bool (N,) for points (N, 3): inside the prism (even-odd rule in the polygon plane)."""
        along = points[:, self.axis]
        plane = np.delete(points, self.axis, axis=1)
        inside = np.zeros(len(points), dtype=bool)
        x, y = plane[:, 0], plane[:, 1]
        a, b = self.polygon, np.roll(self.polygon, -1, axis=0)
        for (xa, ya), (xb, yb) in zip(a, b):
            crosses = (ya > y) != (yb > y)
            with np.errstate(divide="ignore", invalid="ignore"):
                x_cross = xa + (y - ya) * (xb - xa) / (yb - ya)
            inside ^= crosses & (x < x_cross)
        return inside & (along >= self.axis_min) & (along <= self.axis_max)


def read_crop(path: PathLike) -> CropVolume:
    """Read an open3d SelectionPolygonVolume json."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: crop volume not found")
    try:
        data = json.loads(path.read_text())
        axis = _AXES[str(data["orthogonal_axis"]).upper()]
        polygon = np.asarray(data["bounding_polygon"], dtype=np.float64)
        crop = CropVolume(axis, float(data["axis_min"]), float(data["axis_max"]),
                          np.delete(polygon, axis, axis=1) if polygon.shape[1] == 3 else polygon)
    except (ValueError, KeyError, TypeError, IndexError) as err:
        raise MVSDataError(f"{path}: not a SelectionPolygonVolume crop file ({type(err).__name__}: {err})") from None
    return crop


def read_alignment(path: PathLike) -> np.ndarray:
    """The 4x4 matrix of a ``_trans.txt`` file."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: alignment not found")
    try:
        matrix = np.loadtxt(path, dtype=np.float64)
    except ValueError as err:
        raise MVSDataError(f"{path}: cannot read the 4x4 alignment: {err}") from None
    if matrix.shape != (4, 4):
        raise MVSDataError(f"{path}: expected a 4x4 alignment, got shape {matrix.shape}")
    return matrix


def _transform(points: np.ndarray, matrix: np.ndarray) -> np.ndarray:
    # einsum, not @: a (N, 3) x (3, 3) product gains nothing from BLAS threads, which stall on a busy machine
    return np.einsum("ij,nj->ni", matrix[:3, :3], points) + matrix[:3, 3]


def _fit_similarity(source: np.ndarray, target: np.ndarray, with_scaling: bool) -> np.ndarray:
    """4x4 (scale c, rotation R, translation t) minimising sum |c R s + t - target|^2 over paired points (N, 3)
    (Umeyama; c = 1 without scaling)."""
    mu_s, mu_t = source.mean(0), target.mean(0)
    centred = source - mu_s
    u, singular, vt = np.linalg.svd(np.einsum("ni,nj->ij", centred, target - mu_t))
    flip = np.array([1.0, 1.0, np.sign(np.linalg.det(vt.T @ u.T))])
    rotation = vt.T @ np.diag(flip) @ u.T
    scale = float(singular @ flip / np.einsum("ni,ni->", centred, centred)) if with_scaling else 1.0
    matrix = np.eye(4)
    matrix[:3, :3], matrix[:3, 3] = scale * rotation, mu_t - scale * rotation @ mu_s
    return matrix


def icp_point_to_point(source: np.ndarray, target: np.ndarray, init: np.ndarray, threshold: float,
                       iterations: int = 20, tolerance: float = 1e-6, with_scaling: bool = True) -> np.ndarray:
    """Point-to-point ICP: 4x4 mapping ``source`` (N, 3) onto ``target`` (M, 3), starting at ``init``, using the
    nearest-neighbour pairs closer than ``threshold``; stops when the inlier RMSE stops improving. Like the
    toolbox (open3d's TransformationEstimationPointToPoint(True)) it estimates a scale too unless told not to."""
    tree = cKDTree(target)
    matrix, last_rmse = init.copy(), np.inf
    for _ in range(iterations):
        dist, idx = tree.query(_transform(source, matrix), k=1, distance_upper_bound=threshold, workers=-1)
        pairs = np.isfinite(dist)
        if pairs.sum() < 3:
            break
        matrix = _fit_similarity(_transform(source[pairs], matrix), target[idx[pairs]], with_scaling) @ matrix
        rmse = float(np.sqrt(np.mean(dist[pairs] ** 2)))
        if np.isfinite(last_rmse) and last_rmse - rmse <= tolerance * last_rmse:  # <=: a perfect fit ends too
            break
        last_rmse = rmse
    return matrix


def refine_alignment(pred: np.ndarray, gt: np.ndarray, init: np.ndarray, crop: CropVolume, tau: float) -> np.ndarray:
    """The toolbox's three ICP rounds (:data:`ICP_ROUNDS`) on cropped, downsampled copies."""
    matrix = init
    gt_in = gt[crop.contains(gt)]
    for voxel, threshold in ICP_ROUNDS:
        moved = _transform(pred, matrix)
        source = pred[crop.contains(moved)]
        target = gt_in
        if voxel is not None:
            # downsample in the GT frame, then map back: the voxel grid is the GT's
            source = _transform(voxel_downsample(_transform(source, matrix), voxel * tau), np.linalg.inv(matrix))
            target = voxel_downsample(gt_in, voxel * tau)
        if len(source) >= 3 and len(target) >= 3:
            matrix = icp_point_to_point(source, target, matrix, threshold * tau)
    return matrix


def precision_recall(pred: np.ndarray, gt: np.ndarray, tau: float) -> dict:
    """Precision, recall, F-score in % of two aligned, cropped clouds (N, 3), (M, 3) at distance ``tau``."""
    precision = 100.0 * float(np.mean(nearest_distances(pred, gt) < tau)) if len(pred) else 0.0
    recall = 100.0 * float(np.mean(nearest_distances(gt, pred) < tau)) if len(gt) else 0.0
    fscore = 2 * precision * recall / (precision + recall) if precision + recall > 0 else 0.0
    return {"precision": precision, "recall": recall, "fscore": fscore}


def _scene_file(gt_dir: Path, scene: str, suffix: str) -> Path:
    for folder in (gt_dir, gt_dir / scene):
        if (folder / f"{scene}{suffix}").is_file():
            return folder / f"{scene}{suffix}"
    return gt_dir / f"{scene}{suffix}"  # missing: the reader's error names the expected path


def evaluate_scene(pred_ply: PathLike, gt_dir: PathLike, scene: str, tau: float | None = None,
                   icp: bool = True) -> dict:
    """Precision, recall and F-score (%) of ``pred_ply`` against training ``scene`` at ``tau`` (default
    :data:`TAU`), with the alignment used and the fusion settings of the PLY's sidecar."""
    if tau is None:
        if scene not in TAU:
            raise ValueError(f"no default tau for scene {scene!r}; known: {', '.join(TAU)} (or pass tau)")
        tau = TAU[scene]
    gt_dir = Path(gt_dir)
    gt = read_ply(_scene_file(gt_dir, scene, ".ply")).points
    crop = read_crop(_scene_file(gt_dir, scene, ".json"))
    alignment = read_alignment(_scene_file(gt_dir, scene, "_trans.txt"))
    pred = read_ply(pred_ply).points
    if icp:
        alignment = refine_alignment(pred, gt, alignment, crop, tau)
    moved = _transform(pred, alignment)
    pred_eval = voxel_downsample(moved[crop.contains(moved)], tau / 2)
    gt_eval = voxel_downsample(gt[crop.contains(gt)], tau / 2)
    result = precision_recall(pred_eval, gt_eval, tau)
    sidecar = read_sidecar(pred_ply)
    result.update(scene=scene, tau=tau, alignment=alignment.tolist(), points=int(len(pred)),
                  fusion=sidecar.get("fusion") if sidecar else None)
    return result


def main(argv: Sequence[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(prog="python -m mvsmamba.evaluation.tanks",
                                     description="Tanks-and-Temples training-scene F-score (official protocol)")
    parser.add_argument("--pred", required=True, help="the fused PLY of the scene")
    parser.add_argument("--gt-dir", required=True, help="folder with {scene}.ply, {scene}.json, {scene}_trans.txt")
    parser.add_argument("--scene", required=True, help=f"one of {', '.join(TAU)}")
    parser.add_argument("--tau", type=float, default=None, help="distance threshold (default: the scene's)")
    parser.add_argument("--no-icp", action="store_true", help="use the _trans.txt alignment as it is")
    args = parser.parse_args(argv)
    result = evaluate_scene(args.pred, args.gt_dir, args.scene, args.tau, icp=not args.no_icp)
    print(f"{args.scene}: tau {result['tau']} precision {result['precision']:.2f} % recall {result['recall']:.2f} % "
          f"F-score {result['fscore']:.2f} % (fusion: {result['fusion']})")
    return result


if __name__ == "__main__":
    main()
