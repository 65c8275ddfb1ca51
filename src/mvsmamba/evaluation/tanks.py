"""Tanks-and-Temples local evaluation of the training scenes: the official python_toolbox's protocol, without
open3d, held to the toolbox's own numbers (``tests/evaluation/fixtures/tanks_toolbox.json``).

Ground truth folder per scene (``gt_dir`` or ``gt_dir/{scene}``): ``{scene}.ply`` (GT points), ``{scene}.json``
(crop volume in open3d's SelectionPolygonVolume format: ``orthogonal_axis``, ``axis_min``, ``axis_max``,
``bounding_polygon``), ``{scene}_trans.txt`` (4x4 alignment of the reference COLMAP frame to the GT frame) and, for
a reconstruction in a frame of its own, ``{scene}_COLMAP_SfM.log`` (the reference cameras).

Steps: the starting alignment is ``_trans.txt`` for a cloud in the reference COLMAP frame (fused with the provided
cameras), or, given the ``.log`` of the cameras the cloud was made with, the similarity of
:func:`mvsmamba.evaluation.trajectory.align_trajectory`; refine it with the toolbox's three point-to-point ICP
rounds with scale (:data:`ICP_ROUNDS`, :data:`ICP_CRITERIA`; optional); crop both clouds; voxel downsample at
tau / 2; precision = % of predicted points within tau of the GT, recall = % of GT points within tau of the
prediction; F = 2 P R / (P + R). tau per scene in :data:`TAU` (scene units, metres).

Command line: ``mvsmamba-tanks --pred Barn.ply --gt-dir trainingdata --scene Barn [--traj Barn.log]``
(:mod:`mvsmamba.tools.tanks`).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

from mvsmamba.data.io import MVSDataError
from mvsmamba.evaluation.pointcloud import nearest_distances, voxel_downsample
from mvsmamba.evaluation.trajectory import MAPPED_ABOVE, align_trajectory, fit_similarities, read_log, read_mapping
from mvsmamba.fusion.ply import read_ply, read_sidecar

__all__ = ["TAU", "ICP_ROUNDS", "ICP_CRITERIA", "CropVolume", "read_crop", "read_alignment", "icp_point_to_point",
           "refine_alignment", "precision_recall", "scene_files", "evaluate_scene"]

PathLike = str | Path

TAU = {"Barn": 0.01, "Caterpillar": 0.005, "Church": 0.025, "Courthouse": 0.025, "Ignatius": 0.003,
       "Meetingroom": 0.01, "Truck": 0.005}
# ICP rounds of the toolbox: (voxel size, correspondence threshold) in units of tau; None = no voxel grid (the
# toolbox then keeps every k-th point of a cloud of more than UNIFORM_MAX_POINTS)
ICP_ROUNDS = ((1.0, 80.0), (0.5, 20.0), (None, 2.0))
UNIFORM_MAX_POINTS = 4_000_000
# What the toolbox's ICPConvergenceCriteria(1e-6, 20) means: the arguments are positional (relative fitness,
# relative RMSE), so 20 is an RMSE change in metres (always met) and the iteration cap is open3d's default 30. ICP
# stops after an iteration that changes the fitness by less than 1e-6 and the RMSE by less than 20.
ICP_CRITERIA = {"relative_fitness": 1e-6, "relative_rmse": 20.0, "max_iteration": 30}
_AXES = {"X": 0, "Y": 1, "Z": 2}
_SCENE_FILES = {"gt": ".ply", "crop": ".json", "alignment": "_trans.txt", "reference_log": "_COLMAP_SfM.log",
                "mapping": "_mapping_reference.txt"}


@dataclass
class CropVolume:
    """Prism: ``polygon`` (K, 2) in the two axes other than ``axis`` (0, 1 or 2), between ``axis_min`` and
    ``axis_max`` along ``axis`` (both included)."""

    axis: int
    axis_min: float
    axis_max: float
    polygon: np.ndarray

    def contains(self, points: np.ndarray) -> np.ndarray:
        """Bool (N,) for points (N, 3): inside the prism. open3d's rule, boundary cases included: an edge counts
        when the point's second coordinate lies in (low end, high end], and the point is inside when an odd number
        of those edges cross strictly to its left."""
        along = points[:, self.axis]
        plane = np.delete(points, self.axis, axis=1)
        inside = np.zeros(len(points), dtype=bool)
        x, y = plane[:, 0], plane[:, 1]
        a, b = self.polygon, np.roll(self.polygon, -1, axis=0)
        for (xa, ya), (xb, yb) in zip(a, b):
            crosses = ((ya < y) & (yb >= y)) | ((yb < y) & (ya >= y))
            with np.errstate(divide="ignore", invalid="ignore"):
                x_cross = xa + (y - ya) / (yb - ya) * (xb - xa)
            inside ^= crosses & (x_cross < x)
        return inside & (along >= self.axis_min) & (along <= self.axis_max)

    def crop(self, points: np.ndarray) -> np.ndarray:
        """The points (N, 3) inside, in their order."""
        return points[self.contains(points)]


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


def _pairs(tree: cKDTree, points: np.ndarray, threshold: float) -> tuple[np.ndarray, np.ndarray, float, float]:
    """Each point's nearest target within ``threshold``: source and target indices, fitness (paired share of the
    points) and inlier RMSE (0 and 0 when nothing pairs, as open3d)."""
    dist, idx = tree.query(points, k=1, distance_upper_bound=threshold, workers=-1)
    paired = np.flatnonzero(np.isfinite(dist))
    if not len(paired):
        return paired, paired, 0.0, 0.0
    return paired, idx[paired], len(paired) / len(points), float(np.sqrt(np.mean(dist[paired] ** 2)))


def icp_point_to_point(source: np.ndarray, target: np.ndarray, threshold: float, init: np.ndarray | None = None,
                       with_scaling: bool = True, relative_fitness: float = ICP_CRITERIA["relative_fitness"],
                       relative_rmse: float = ICP_CRITERIA["relative_rmse"],
                       max_iteration: int = ICP_CRITERIA["max_iteration"]) -> np.ndarray:
    """open3d's point-to-point ICP (registration_icp with TransformationEstimationPointToPoint): 4x4 mapping
    ``source`` (N, 3) onto ``target`` (M, 3) from ``init`` (identity), pairing each moved source point with its
    nearest target closer than ``threshold``. Each iteration fits a similarity (a rigid motion without
    ``with_scaling``) to the current pairs, moves the source by it and re-pairs; it stops after an iteration that
    changes the fitness by less than ``relative_fitness`` and the RMSE by less than ``relative_rmse``, or after
    ``max_iteration``. Fewer than 3 pairs fit nothing (open3d would fit a degenerate scale)."""
    tree = cKDTree(target)
    matrix = np.eye(4) if init is None else np.array(init, dtype=np.float64)
    moved = _transform(source, matrix)
    src, tgt, fitness, rmse = _pairs(tree, moved, threshold)
    for _ in range(max_iteration):
        update = fit_similarities(moved[src][None], target[tgt][None], with_scaling)[0] if len(src) >= 3 \
            else np.eye(4)
        matrix, moved = update @ matrix, _transform(moved, update)  # open3d moves the cloud by each update
        last_fitness, last_rmse = fitness, rmse
        src, tgt, fitness, rmse = _pairs(tree, moved, threshold)
        if abs(last_fitness - fitness) < relative_fitness and abs(last_rmse - rmse) < relative_rmse:
            break
    return matrix


def _uniform_downsample(points: np.ndarray, max_points: int = UNIFORM_MAX_POINTS) -> np.ndarray:
    """Every k-th point (the first included), k = round(N / max_points), when there are more than ``max_points``."""
    if len(points) <= max_points:
        return points
    return points[::int(round(len(points) / max_points))]


def refine_alignment(pred: np.ndarray, gt: np.ndarray, init: np.ndarray, crop: CropVolume, tau: float) -> np.ndarray:
    """The toolbox's three ICP rounds (:data:`ICP_ROUNDS`): each moves the prediction by the alignment so far,
    crops both clouds, downsamples them (voxel grid of each cloud's own extent, or every k-th point), runs
    :func:`icp_point_to_point` from the identity and puts its result in front of the alignment."""
    matrix = np.array(init, dtype=np.float64)
    gt_in = crop.crop(gt)
    for voxel, threshold in ICP_ROUNDS:
        source = crop.crop(_transform(pred, matrix))
        if voxel is None:
            source, target = _uniform_downsample(source), _uniform_downsample(gt_in)
        else:
            source, target = voxel_downsample(source, voxel * tau), voxel_downsample(gt_in, voxel * tau)
        if len(source) and len(target):
            matrix = icp_point_to_point(source, target, threshold * tau) @ matrix
    return matrix


def precision_recall(pred: np.ndarray, gt: np.ndarray, tau: float) -> dict:
    """Precision, recall, F-score in % of two aligned, cropped clouds (N, 3), (M, 3) at distance ``tau`` (all 0
    when either is empty, as the toolbox)."""
    if not len(pred) or not len(gt):
        return {"precision": 0.0, "recall": 0.0, "fscore": 0.0}
    precision = 100.0 * float(np.mean(nearest_distances(pred, gt) < tau))
    recall = 100.0 * float(np.mean(nearest_distances(gt, pred) < tau))
    fscore = 2 * precision * recall / (precision + recall) if precision + recall > 0 else 0.0
    return {"precision": precision, "recall": recall, "fscore": fscore}


def _scene_file(gt_dir: Path, scene: str, suffix: str) -> Path:
    for folder in (gt_dir, gt_dir / scene):
        if (folder / f"{scene}{suffix}").is_file():
            return folder / f"{scene}{suffix}"
    # missing: name the path to create, in the scene's own folder when the layout uses those
    return (gt_dir / scene if (gt_dir / scene).is_dir() else gt_dir) / f"{scene}{suffix}"


def scene_files(gt_dir: PathLike, scene: str, trajectory: bool = False) -> dict[str, Path]:
    """The scene's files by role (:data:`_SCENE_FILES`; the reference cameras only with a ``trajectory``), all
    checked to exist: a missing one is named with the path to create, before anything large is read."""
    gt_dir = Path(gt_dir)
    if not gt_dir.is_dir():
        raise FileNotFoundError(f"{gt_dir}: ground-truth folder not found (it holds {scene}.ply, {scene}.json, "
                                f"{scene}_trans.txt, directly or in {scene}/)")
    roles = ("gt", "crop", "alignment") + (("reference_log",) if trajectory else ())
    files = {role: _scene_file(gt_dir, scene, _SCENE_FILES[role]) for role in roles}
    missing = [str(path) for path in files.values() if not path.is_file()]
    if missing:
        raise FileNotFoundError(f"missing ground truth of {scene}: create {', '.join(missing)}")
    files["mapping"] = _scene_file(gt_dir, scene, _SCENE_FILES["mapping"])  # needed for long trajectories only
    return files


def _check_tau(tau: float) -> float:
    if not isinstance(tau, (int, float)) or not math.isfinite(tau) or tau <= 0:
        raise MVSDataError(f"tau must be a positive distance in scene units (metres), got {tau}")
    return float(tau)


def _finite_cloud(path: PathLike, what: str) -> np.ndarray:
    """The points (N, 3) of a PLY without its non-finite ones; an error naming the file when none is left."""
    points = read_ply(path).points
    finite = points[np.isfinite(points).all(1)]
    if not len(finite):
        raise MVSDataError(f"{path}: {what} has no finite point ({len(points)} points in the file)")
    return finite


def evaluate_scene(pred_ply: PathLike, gt_dir: PathLike, scene: str, tau: float | None = None,
                   icp: bool = True, trajectory: PathLike | None = None) -> dict:
    """Precision, recall and F-score (%) of ``pred_ply`` against training ``scene`` at ``tau`` (default
    :data:`TAU`), with the alignment used and the fusion settings of the PLY's sidecar. ``trajectory``: the
    ``.log`` of the cameras the cloud was made with, for a cloud in a frame of its own (without it the cloud must
    be in the reference COLMAP frame). Bad input raises :class:`MVSDataError` or FileNotFoundError (one line)."""
    if tau is None:
        if scene not in TAU:
            raise MVSDataError(f"no default tau for scene {scene!r}; known: {', '.join(TAU)} (or pass tau)")
        tau = TAU[scene]
    tau = _check_tau(tau)
    if not Path(pred_ply).is_file():
        raise FileNotFoundError(f"{pred_ply}: reconstruction not found")
    if trajectory is not None and not Path(trajectory).is_file():
        raise FileNotFoundError(f"{trajectory}: camera trajectory (.log) not found")
    files = scene_files(gt_dir, scene, trajectory is not None)
    crop = read_crop(files["crop"])
    alignment = read_alignment(files["alignment"])
    pred = _finite_cloud(pred_ply, "the reconstruction")
    if trajectory is not None:
        poses = read_log(trajectory)
        mapping = read_mapping(files["mapping"]) if len(poses) > MAPPED_ABOVE else None
        alignment = align_trajectory(poses, read_log(files["reference_log"]), alignment, mapping)
    gt = _finite_cloud(files["gt"], "the ground truth")
    gt_in = crop.crop(gt)
    if not len(gt_in):
        raise MVSDataError(f"{files['gt']}: no ground-truth point lies inside the crop {files['crop']}")
    if not crop.contains(_transform(pred, alignment)).any():
        hint = ("are these the cameras the cloud was made with?" if trajectory is not None else
                "a cloud in a frame of its own needs the .log of its cameras (--traj)")
        raise MVSDataError(f"{pred_ply}: no point lies inside the crop {files['crop']} once aligned; {hint}")
    if icp:
        alignment = refine_alignment(pred, gt, alignment, crop, tau)
    pred_eval = voxel_downsample(crop.crop(_transform(pred, alignment)), tau / 2)
    gt_eval = voxel_downsample(gt_in, tau / 2)
    result = precision_recall(pred_eval, gt_eval, tau)
    sidecar = read_sidecar(pred_ply)
    result.update(scene=scene, tau=tau, alignment=alignment.tolist(), points=int(len(pred)),
                  fusion=sidecar.get("fusion") if sidecar else None)
    return result
