"""Procedural scenes written in the MVSNet evaluation layout (see :mod:`mvsmamba.data.mvs_eval`), for tests.

Per scene ``root/{scan}``: ``images/{vid:08d}.jpg`` (JPEG quality 95) at ``image_size`` (the full resolution),
``{camera_set}/{vid:08d}_cam.txt`` with the full-resolution K, ``pair.txt``, and the ground truth
``depth_gt/{vid:08d}.pfm`` (z-depth in mm, 0 = no surface), which the real layouts do not have.

Depth lines per ``kind``: "dtu_test" writes DTU's 2-number line "425 2.5"; "tanks"/"eth3d" write 4 numbers
"MIN INTERVAL 192 MAX" with the synthetic range [425, 933.8], except Tanks' long-range ``camera_set="cams"``,
which writes [212.5, 8500] (ratio 40) so that the reader's long-range warning fires for intermediate scenes.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from mvsmamba.data.sample import best_sources
from mvsmamba.data.io import Camera, MVSDataError, write_cam_file, write_pair_file, write_pfm
from mvsmamba.synthetic.dtu_like import (
    DEPTH_RANGE,
    make_cameras,
    make_scene,
    texture_bank,
    depth_view_scores,
)

__all__ = ["write_eval_layout", "KINDS", "LONG_RANGE"]

KINDS = ("dtu_test", "tanks", "eth3d")
DEPTH_MIN, DEPTH_INTERVAL, NUM_DEPTHS = 425.0, 2.5, 192
LONG_RANGE = (212.5, 8500.0)


def _write_jpg(path: Path, img: np.ndarray) -> None:
    rgb8 = np.clip(np.rint(img * 255.0), 0, 255).astype(np.uint8)
    ok, buf = cv2.imencode(".jpg", np.ascontiguousarray(rgb8[..., ::-1]), [cv2.IMWRITE_JPEG_QUALITY, 95])
    if not ok:
        raise MVSDataError(f"{path}: cannot encode JPEG of shape {img.shape}")
    path.parent.mkdir(parents=True, exist_ok=True)
    buf.tofile(str(path))


def _depth_line(kind: str, camera_set: str) -> dict:
    if kind == "dtu_test":
        return {"depth_min": DEPTH_MIN, "depth_interval": DEPTH_INTERVAL}
    lo, hi = LONG_RANGE if (kind == "tanks" and camera_set == "cams") else DEPTH_RANGE
    return {"depth_min": lo, "depth_interval": (hi - lo) / NUM_DEPTHS, "depth_num": NUM_DEPTHS, "depth_max": hi}


def write_eval_layout(
    root: str | Path,
    scenes: list[str] | tuple[str, ...],
    image_size: tuple[int, int],
    n_views: int = 8,
    seed: int = 0,
    kind: str = "dtu_test",
    camera_set: str = "cams",
    n_sources: int | None = None,
) -> Path:
    """Write ``scenes`` (folder names, e.g. "scan1" or "intermediate/Family") at ``image_size`` = (H, W) full
    resolution with ``n_views`` DTU-like cameras each; pair.txt lists ``n_sources`` (default all others) sources.
    Returns ``root``."""
    if kind not in KINDS:
        raise ValueError(f"kind must be one of {KINDS}, got {kind!r}")
    if n_views < 2 or not scenes:
        raise ValueError(f"need n_views >= 2 and a scene, got {n_views} and {scenes}")
    root = Path(root)
    height, width = int(image_size[0]), int(image_size[1])
    cams = make_cameras(n_views, (height, width), seed)
    textures = texture_bank(seed)
    line = _depth_line(kind, camera_set)
    for scan in scenes:
        folder = root / scan
        scene = make_scene(scan, seed, (height, width), 1, textures)
        depths = np.zeros((n_views, height, width), dtype=np.float32)
        for vid, cam in enumerate(cams):
            depth, ids, grid = scene.raycast(cam.K, cam.extrinsic, height, width)
            albedo, normal = scene.albedo_normal(grid, depth, ids)
            _write_jpg(folder / "images" / f"{vid:08d}.jpg", scene.shade(albedo, normal, 0))
            depths[vid] = np.where(np.isfinite(depth), depth, 0.0)
            write_pfm(folder / "depth_gt" / f"{vid:08d}.pfm", depths[vid])
            write_cam_file(folder / camera_set / f"{vid:08d}_cam.txt", Camera(cam.extrinsic, cam.K, **line))
        scores = depth_view_scores(cams, depths)
        write_pair_file(folder / "pair.txt", best_sources(scores, min(n_sources or n_views - 1, n_views - 1)))
    return root
