"""Small synthetic Tanks-and-Temples scenes, generated from seeds: the inputs on which the official toolbox's numbers
in ``tests/evaluation/fixtures/tanks_toolbox.json`` were produced (see that file's ``command``) and on which our
evaluation is held to them. Each case writes a scene folder (GT ``{scene}.ply``, crop ``{scene}.json``,
``{scene}_trans.txt``, reference cameras ``{scene}_COLMAP_SfM.log``) and a reconstruction ``pred.ply`` with,
for the trajectory cases, the ``pred.log`` of its cameras."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from mvsmamba.fusion.ply import write_ply

BOX = np.array([0.16, 0.12, 0.08])  # metres, for tau 0.01; a scene is scaled by tau / 0.01

#: case -> scene, perturbation of the reconstruction (in units of tau where lengths), whether the toolbox's
#: trajectory step is used (the reconstruction then lies in its own frame, given by its cameras)
CASES = {
    "aligned": {"scene": "Barn"},
    "rotated_half_degree": {"scene": "Barn", "rotate": 0.5, "shift": (1.0, -1.0, 0.5)},
    "scaled_2_percent": {"scene": "Barn", "scale": 1.02},
    "outliers_20_percent": {"scene": "Barn", "outliers": 0.2},
    "ignatius_rotated": {"scene": "Ignatius", "rotate": 0.5, "shift": (1.0, -1.0, 0.5)},
    "ignatius_scaled": {"scene": "Ignatius", "scale": 1.02},
    "ignatius_outliers": {"scene": "Ignatius", "outliers": 0.2},
    "own_frame": {"scene": "Barn", "rotate": 0.5, "own_frame": True},
    # the scene of the earlier test that held ICP to F > 99: a 2.5 mm grid on a 40 x 30 x 20 cm box, turned 1
    # degree about z and shifted (3, -2, 1) tau
    "grid_rotated_one_degree": {"scene": "Barn", "grid": True},
}
TAU = {"Barn": 0.01, "Ignatius": 0.003}
GT_POINTS, PRED_POINTS = 4000, 4000


def rotation(degrees: float, axis=(0.0, 0.0, 1.0)) -> np.ndarray:
    """3x3 rotation by ``degrees`` about ``axis`` (Rodrigues)."""
    k = np.asarray(axis, dtype=np.float64) / np.linalg.norm(axis)
    cross = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    a = np.radians(degrees)
    return np.eye(3) + np.sin(a) * cross + (1 - np.cos(a)) * cross @ cross


def box_samples(count: int, size: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """``count`` points (N, 3) drawn uniformly on the surface of a box with a corner at the origin."""
    areas = np.array([size[1] * size[2], size[0] * size[2], size[0] * size[1]]).repeat(2)
    face = rng.choice(6, count, p=areas / areas.sum())
    points = rng.uniform(0, 1, (count, 3)) * size
    axis = face // 2
    points[np.arange(count), axis] = np.where(face % 2, size[axis], 0.0)
    return points


def similarity(scale: float, rot: np.ndarray, shift) -> np.ndarray:
    matrix = np.eye(4)
    matrix[:3, :3], matrix[:3, 3] = scale * rot, shift
    return matrix


def apply(matrix: np.ndarray, points: np.ndarray) -> np.ndarray:
    return points @ matrix[:3, :3].T + matrix[:3, 3]


def write_log(path: Path, poses: np.ndarray) -> None:
    """A ``.log`` trajectory: per camera a line ``i i n`` and its 4x4 camera-to-world pose."""
    lines = []
    for i, pose in enumerate(poses):
        lines.append(f"{i} {i} {len(poses)}")
        lines.extend(" ".join(f"{v:.12f}" for v in row) for row in pose)
    path.write_text("\n".join(lines) + "\n")


def camera_poses(count: int, centre: np.ndarray, radius: float) -> np.ndarray:
    """(count, 4, 4) poses on a circle around ``centre``, slightly varying in height."""
    angles = np.linspace(0, 2 * np.pi, count, endpoint=False)
    poses = np.tile(np.eye(4), (count, 1, 1))
    poses[:, :3, 3] = centre + np.stack([radius * np.cos(angles), radius * np.sin(angles),
                                         0.2 * radius * np.sin(3 * angles)], 1)
    for pose, angle in zip(poses, angles):
        pose[:3, :3] = rotation(np.degrees(angle) + 90.0)
    return poses


def box_grid(size=(0.4, 0.3, 0.2), step=0.0025) -> np.ndarray:
    """Points (N, 3) on the six faces of a box with a corner at the origin, ``step`` apart (metres)."""
    faces = []
    for axis in range(3):
        u, v = [a for a in range(3) if a != axis]
        gu, gv = np.meshgrid(np.arange(0, size[u] + 1e-9, step), np.arange(0, size[v] + 1e-9, step))
        for level in (0.0, size[axis]):
            face = np.zeros((gu.size, 3))
            face[:, u], face[:, v], face[:, axis] = gu.ravel(), gv.ravel(), level
            faces.append(face)
    return np.unique(np.round(np.concatenate(faces), 9), axis=0)


def write_scene(root: Path, scene: str, gt: np.ndarray, polygon, z_range, trans=np.eye(4)) -> Path:
    """GT ply, crop json (a prism along z over ``polygon`` (K, 3) with z ignored) and ``_trans.txt`` of ``scene``
    in ``root``; returns ``root``."""
    root.mkdir(parents=True, exist_ok=True)
    write_ply(root / f"{scene}.ply", gt)
    (root / f"{scene}.json").write_text(json.dumps({
        "class_name": "SelectionPolygonVolume", "orthogonal_axis": "Z", "axis_min": float(z_range[0]),
        "axis_max": float(z_range[1]), "bounding_polygon": np.asarray(polygon, dtype=float).tolist(),
        "version_major": 1, "version_minor": 0}))
    np.savetxt(root / f"{scene}_trans.txt", trans)
    return root


def write_grid_case(root: Path) -> dict:
    gt = box_grid()
    centre, tau = gt.mean(0), TAU["Barn"]
    pred = (gt - centre) @ rotation(1.0).T + centre + np.array([3.0, -2.0, 1.0]) * tau
    polygon = [[-0.1, -0.1, 0.0], [0.6, -0.1, 0.0], [0.6, 0.5, 0.0], [-0.1, 0.5, 0.0]]
    scene_dir = write_scene(root / "Barn", "Barn", gt, polygon, (-0.1, 0.3))
    write_ply(root / "pred.ply", pred)
    return {"scene": "Barn", "gt_dir": scene_dir, "pred": root / "pred.ply", "traj": None}


def write_case(root: Path, name: str) -> dict:
    """Write case ``name`` of :data:`CASES` under ``root``; returns the paths (``gt_dir``, ``pred``, ``traj``: None
    unless the case uses the trajectory step) and the scene."""
    case = CASES[name]
    if case.get("grid"):
        return write_grid_case(root)
    scene, tau = case["scene"], TAU[case["scene"]]
    size = BOX * tau / 0.01
    rng = np.random.default_rng(list(CASES).index(name))
    gt = box_samples(GT_POINTS, size, rng)
    # the GT frame is the COLMAP frame moved by _trans.txt (a similarity, as the benchmark's are)
    trans = similarity(1.5, rotation(20.0, (1.0, 2.0, 3.0)), (0.3, -0.2, 0.1))
    pred = box_samples(PRED_POINTS, size, rng) + rng.normal(0, tau / 4, (PRED_POINTS, 3))
    centre = size / 2
    error = similarity(case.get("scale", 1.0), rotation(case.get("rotate", 0.0), (1.0, 1.0, 1.0)),
                       np.asarray(case.get("shift", (0.0, 0.0, 0.0))) * tau)
    error[:3, 3] += centre - error[:3, :3] @ centre  # about the box centre
    pred = apply(error, pred)
    if case.get("outliers"):
        extra = int(round(case["outliers"] / (1 - case["outliers"]) * len(pred)))
        pred = np.concatenate([pred, rng.uniform(-0.1 * size, 1.1 * size, (extra, 3))])
    # the crop: a z prism around the moved box, 10 % larger on each side
    corners = apply(trans, np.array([[x, y, z] for x in (-0.1, 1.1) for y in (-0.1, 1.1) for z in (-0.1, 1.1)])
                    * size)
    (lo_x, lo_y, lo_z), (hi_x, hi_y, hi_z) = corners.min(0), corners.max(0)
    polygon = [[lo_x, lo_y, 0.0], [hi_x, lo_y, 0.0], [hi_x, hi_y, 0.0], [lo_x, hi_y, 0.0]]
    scene_dir = write_scene(root / scene, scene, apply(trans, gt), polygon, (lo_z, hi_z), trans)
    reference = camera_poses(40, centre, 4 * size.max())
    write_log(scene_dir / f"{scene}_COLMAP_SfM.log", reference)
    traj = None
    if case.get("own_frame"):
        # the reconstruction and its cameras in a frame of their own: a similarity away from COLMAP's
        own = similarity(0.7, rotation(60.0, (0.0, 1.0, 1.0)), (2.0, 1.0, -3.0))
        pred = apply(own, pred)
        traj = root / "pred.log"
        poses = reference.copy()
        poses[:, :3, :3] = rotation(60.0, (0.0, 1.0, 1.0)) @ reference[:, :3, :3]
        poses[:, :3, 3] = apply(own, reference[:, :3, 3])
        poses[[5, 17, 30], :3, 3] += [1.0, -0.5, 0.8]  # three cameras the reconstruction got wrong
        write_log(traj, poses)
    write_ply(root / "pred.ply", pred)
    return {"scene": scene, "gt_dir": scene_dir, "pred": root / "pred.ply", "traj": traj}
