"""A procedural scene written as a COLMAP sparse model + images (see :mod:`mvsmamba.data.colmap`).

``root/images/view_{vid:03d}.jpg`` and ``root/sparse/{cameras,images,points3D}.{txt|bin}``: one PINHOLE camera per
view (COLMAP's corner convention, so cx, cy = generator's + 0.5), poses from the generator's world->camera
extrinsics, and 3D points = surface samples on a grid of every view's depth map, kept when visible (depth test) in
at least 2 views; their tracks list those views.
"""

from __future__ import annotations

import zlib
from pathlib import Path

import numpy as np

from mvsmamba.data.colmap import ColmapCamera, ColmapImage, ColmapModel, ColmapPoint, rotmat_to_qvec, write_model
from mvsmamba.data.io import write_image
from mvsmamba.synthetic.dtu_like import ViewCamera, valid_depth, make_cameras, make_scene

__all__ = ["write_colmap_model", "image_name"]


def image_name(vid: int) -> str:
    return f"view_{vid:03d}.jpg"


def write_colmap_model(root: str | Path, n_views: int = 6, image_size: tuple[int, int] = (128, 192), seed: int = 0,
                       binary: bool = False, points_per_view: int = 150) -> dict:
    """Write the model and images under ``root``; returns ``{"cameras": [ViewCamera], "names": [str],
    "model": ColmapModel, "depths": (V, H, W) float32 (0 = none)}`` for tests."""
    root = Path(root)
    height, width = image_size
    cams: list[ViewCamera] = make_cameras(n_views, image_size, seed)
    world = make_scene("colmap", seed, image_size, n_lights=1)
    depths = np.zeros((n_views, height, width), dtype=np.float32)
    for vid, cam in enumerate(cams):
        raw, ids, grid = world.raycast(cam.K, cam.extrinsic, height, width)
        depths[vid] = valid_depth(raw)[0]
        albedo, normal = world.albedo_normal(grid, np.where(np.isfinite(raw), raw, 0.0), ids)
        write_image(root / "images" / image_name(vid), world.shade(albedo, normal, 0))

    K = np.stack([c.K for c in cams])
    E = np.stack([c.extrinsic for c in cams])
    rng = np.random.default_rng(np.random.SeedSequence([seed, zlib.crc32(b"colmap-points")]))
    obs: list[list[tuple[float, float, int]]] = [[] for _ in cams]
    points: dict[int, ColmapPoint] = {}
    for i, cam in enumerate(cams):
        ys = rng.integers(0, height, points_per_view)
        xs = rng.integers(0, width, points_per_view)
        d = depths[i, ys, xs].astype(np.float64)
        keep = d > 0
        ray = np.linalg.solve(cam.K, np.stack([xs[keep], ys[keep], np.ones(keep.sum())]))
        Xc = ray * d[keep]
        X = (cam.extrinsic[:3, :3].T @ (Xc - cam.extrinsic[:3, 3:4])).T          # (P, 3) world
        Xs = np.einsum("vij,pj->vpi", E[:, :3, :3], X) + E[:, None, :3, 3]      # (V, P, 3)
        z = Xs[..., 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            u = K[:, None, 0, 0] * Xs[..., 0] / z + K[:, None, 0, 2]
            v = K[:, None, 1, 1] * Xs[..., 1] / z + K[:, None, 1, 2]
        ui, vi = np.rint(u), np.rint(v)
        inside = (z > 0) & (ui >= 0) & (ui <= width - 1) & (vi >= 0) & (vi <= height - 1)
        seen = depths[np.arange(n_views)[:, None], np.where(inside, vi, 0).astype(int), np.where(inside, ui, 0).astype(int)]
        visible = inside & (seen > 0) & (np.abs(seen - z) < 0.01 * z)
        for p in range(len(X)):
            track = np.nonzero(visible[:, p])[0]
            if len(track) < 2:
                continue
            pid = len(points) + 1
            idxs = []
            for j in track:
                idxs.append(len(obs[j]))
                obs[j].append((u[j, p] + 0.5, v[j, p] + 0.5, pid))  # COLMAP pixel centres are at +0.5
            points[pid] = ColmapPoint(pid, X[p], rng.integers(0, 256, 3).astype(np.uint8), 0.5,
                                      track.astype(np.int64) + 1, np.array(idxs, np.int64))

    cameras, images = {}, {}
    for vid, cam in enumerate(cams):
        fx, fy, cx, cy = cam.K[0, 0], cam.K[1, 1], cam.K[0, 2] + 0.5, cam.K[1, 2] + 0.5
        cameras[vid + 1] = ColmapCamera(vid + 1, "PINHOLE", width, height, np.array([fx, fy, cx, cy]))
        arr = np.array(obs[vid], dtype=np.float64).reshape(-1, 3)
        images[vid + 1] = ColmapImage(vid + 1, rotmat_to_qvec(cam.extrinsic[:3, :3]), cam.extrinsic[:3, 3].copy(),
                                      vid + 1, image_name(vid), arr[:, :2].copy(), arr[:, 2].astype(np.int64))
    model = ColmapModel(cameras, images, points)
    write_model(root / "sparse", model, binary=binary)
    return {"cameras": cams, "names": [image_name(v) for v in range(n_views)], "model": model, "depths": depths}
