"""DTU evaluation ground truth for the procedural scenes, in the official "SampleSet/MVS Data" layout read by
:mod:`mvsmamba.evaluation.dtu`.

Per scan ``scanN``: ``Points/stl/stl{N:03d}_total.ply`` = the surface seen by the cameras (every view's exact
depth map rendered at ``render_scale`` times the image resolution, back-projected, then greedily thinned to
``spacing_mm``, as DTU's stl points are); ``ObsMask/ObsMask{N}_10.mat`` = ``ObsMask`` (the cells of
``res_mm`` within ``mask_margin_mm`` of a surface point, so that the mask, like DTU's, bounds where ground truth
exists but keeps outliers of up to 10 mm in the accuracy), ``BB`` (2, 3) and ``Res``; ``ObsMask/Plane{N}.mat`` = ``P``,
the background plane moved ``plane_offset_mm`` away from the cameras so that the ground itself counts as above
(P @ [x, 1] > 0 towards the cameras).

Scenes and cameras are those of :func:`generate_dtu_like` / :func:`write_eval_layout` with the same ``seed``,
scan names and ``n_views`` (the geometry does not depend on the image size).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import scipy.io
from scipy import ndimage

from mvsmamba.synthetic.dtu_like import DEFAULT_SCANS, make_cameras, make_scene, valid_depth
from mvsmamba.evaluation.dtu import ground_truth_paths
from mvsmamba.evaluation.pointcloud import greedy_downsample
from mvsmamba.fusion.ply import write_ply

__all__ = ["write_dtu_eval_ground_truth", "surface_points"]


def _scaled_intrinsic(K: np.ndarray, scale: int) -> np.ndarray:
    """K of the same camera at ``scale`` times the resolution (integer pixel coordinates stay pixel centres)."""
    K_s = K.copy()
    K_s[:2] *= scale
    K_s[:2, 2] += (scale - 1) / 2
    return K_s


def surface_points(scan: str, image_size: tuple[int, int] = (128, 192), n_views: int = 49, seed: int = 0,
                   render_scale: int = 2, spacing_mm: float = 0.2) -> np.ndarray:
    """Visible surface points (M, 3) in mm of ``scan``'s scene, at least ``spacing_mm`` apart."""
    height, width = image_size[0] * render_scale, image_size[1] * render_scale
    scene = make_scene(scan, seed, image_size, 1)
    chunks = []
    for cam in make_cameras(n_views, image_size, seed):
        K = _scaled_intrinsic(cam.K, render_scale)
        depth, valid = valid_depth(scene.raycast(K, cam.extrinsic, height, width)[0])
        ys, xs = np.nonzero(valid)
        rays = np.linalg.solve(K, np.stack([xs, ys, np.ones_like(xs)]).astype(np.float64))
        cam_points = rays * depth[ys, xs].astype(np.float64)
        R, t = cam.extrinsic[:3, :3], cam.extrinsic[:3, 3:]
        chunks.append((R.T @ (cam_points - t)).T)
    points = np.concatenate(chunks)
    return points[greedy_downsample(points, spacing_mm, seed)]


def _ground_plane(scan: str, seed: int, image_size: tuple[int, int], n_views: int, offset_mm: float) -> np.ndarray:
    ground = make_scene(scan, seed, image_size, 1).primitives[0]
    normal = ground.frame[:, 2] / np.linalg.norm(ground.frame[:, 2])
    centres = np.mean([c.centre for c in make_cameras(n_views, image_size, seed)], axis=0)
    if normal @ (centres - ground.origin) < 0:
        normal = -normal
    return np.append(normal, offset_mm - normal @ ground.origin)


def write_dtu_eval_ground_truth(root: str | Path, scans: tuple[str, ...] | list[str] = DEFAULT_SCANS,
                                image_size: tuple[int, int] = (128, 192), n_views: int = 49, seed: int = 0,
                                render_scale: int = 2, spacing_mm: float = 0.2, res_mm: float = 2.0,
                                mask_margin_mm: float = 10.0, plane_offset_mm: float = 1.0) -> Path:
    """Write the official DTU evaluation files of the synthetic ``scans`` ("scan1", ...) under ``root`` (the
    "MVS Data" folder); returns ``root``."""
    root = Path(root)
    for scan in scans:
        paths = ground_truth_paths(root, scan)
        points = surface_points(scan, image_size, n_views, seed, render_scale, spacing_mm)
        write_ply(paths["stl"], points)
        margin = mask_margin_mm + res_mm
        bb = np.stack([points.min(0) - margin, points.max(0) + margin])
        shape = np.ceil((bb[1] - bb[0]) / res_mm).astype(int) + 1
        cells = np.floor((points - bb[0]) / res_mm + 0.5).astype(int)
        occupied = np.zeros(shape, dtype=bool)
        occupied[cells[:, 0], cells[:, 1], cells[:, 2]] = True
        mask = ndimage.distance_transform_edt(~occupied, sampling=res_mm) <= mask_margin_mm
        paths["obs_mask"].parent.mkdir(parents=True, exist_ok=True)
        scipy.io.savemat(paths["obs_mask"], {"ObsMask": mask, "BB": bb, "Res": np.array([[res_mm]])},
                         do_compression=True)
        plane = _ground_plane(scan, seed, image_size, n_views, plane_offset_mm)
        scipy.io.savemat(paths["plane"], {"P": plane.reshape(4, 1)})
    return root
