"""Procedural scenes written in the low-res BlendedMVS layout (see :mod:`mvsmamba.data.blendedmvs`).

Per scene: ``blended_images/{vid:08d}.jpg``, ``rendered_depth_maps/{vid:08d}.pfm`` (0 = no depth),
``cams/{vid:08d}_cam.txt`` with a 4-number depth line ``DEPTH_MIN DEPTH_INTERVAL DEPTH_NUM DEPTH_MAX`` and
``cams/pair.txt``. Like real BlendedMVS, every scene lives in its own arbitrary unit: the generator's mm world is
multiplied by a per-scene factor (``SCENE_UNITS``, translations and depths alike, K unchanged), so a reader must
normalise to use one depth hypothesis range for all scenes.
"""

from __future__ import annotations

import zlib
from pathlib import Path

import numpy as np

from mvsmamba.data.sample import best_sources
from mvsmamba.data.io import Camera, write_cam_file, write_image, write_pair_file, write_pfm
from mvsmamba.synthetic.dtu_like import (
    valid_depth,
    make_cameras,
    make_scene,
    texture_bank,
    depth_view_scores,
)

__all__ = ["write_blendedmvs_layout", "scene_unit", "DEPTH_NUM"]

DEPTH_NUM = 128
SCENE_UNITS = (0.002, 0.05)  # range of the per-scene mm -> scene-unit factor


def scene_unit(scene: str, seed: int) -> float:
    """The factor (scene units per mm) that scene ``scene`` of ``seed`` is written in."""
    rng = np.random.default_rng(np.random.SeedSequence([seed, zlib.crc32(scene.encode()), 0xB1E]))
    return float(rng.uniform(*SCENE_UNITS))


def write_blendedmvs_layout(root: str | Path, scenes: list[str] | tuple[str, ...], image_size: tuple[int, int] = (128, 192),
                            n_views: int = 8, seed: int = 0, n_sources: int = 10) -> Path:
    """Write ``scenes`` with ``n_views`` views of ``image_size`` = (H, W) under ``root``; returns ``root``.

    Cameras differ per scene (seeded by the scene name). The depth line brackets each view's valid depths with a
    2 % margin; pair.txt holds the ``min(n_sources, n_views - 1)`` best views by MVSNet's score.
    """
    root = Path(root)
    height, width = image_size
    textures = texture_bank(seed)
    for scene in scenes:
        unit = scene_unit(scene, seed)
        cams = make_cameras(n_views, image_size, seed + zlib.crc32(scene.encode()))
        world = make_scene(scene, seed, image_size, n_lights=1, textures=textures)
        depths = np.zeros((n_views, height, width), dtype=np.float32)
        base = root / scene
        for vid, cam in enumerate(cams):
            raw, ids, grid = world.raycast(cam.K, cam.extrinsic, height, width)
            depth, valid = valid_depth(raw)
            albedo, normal = world.albedo_normal(grid, np.where(np.isfinite(raw), raw, 0.0), ids)
            write_image(base / "blended_images" / f"{vid:08d}.jpg", world.shade(albedo, normal, 0))
            depths[vid] = depth
            write_pfm(base / "rendered_depth_maps" / f"{vid:08d}.pfm", depth * np.float32(unit))
            d_min, d_max = float(depth[valid].min()) * 0.98 * unit, float(depth[valid].max()) * 1.02 * unit
            E = cam.extrinsic.copy()
            E[:3, 3] *= unit
            write_cam_file(base / "cams" / f"{vid:08d}_cam.txt",
                           Camera(E, cam.K, d_min, (d_max - d_min) / (DEPTH_NUM - 1), DEPTH_NUM, d_max))
        # Scores are unit-free (angles and visibility), so the mm depths serve.
        pairs = best_sources(depth_view_scores(cams, depths), min(n_sources, n_views - 1))
        write_pair_file(base / "cams" / "pair.txt", pairs)
    return root
