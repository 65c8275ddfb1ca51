"""What a user of ``data=photos`` looks at: the fused cloud rendered from a few cameras, and a contact sheet of
photo / depth / confidence per view."""
from __future__ import annotations

from collections.abc import Sequence

import cv2
import numpy as np

from mvsmamba.visualization.colormaps import colorize, confidence_to_rgb, depth_to_rgb, value_range
from mvsmamba.visualization.pointcloud import subsample_points

__all__ = ["render_points", "cloud_picture", "contact_sheet"]

BACKGROUND = 245  # light grey: where no point falls
#: points drawn at most (a fixed random subset): a picture of 640 px shows no more, and millions take a minute
PICTURE_POINTS = 300_000


def render_points(points: np.ndarray, colours: np.ndarray | None, K: np.ndarray, extrinsic: np.ndarray,
                  size: tuple[int, int], radius: int = 1) -> np.ndarray:
    """(H, W, 3) uint8: ``points`` (N, 3) seen by the camera K (3, 3), world->camera ``extrinsic`` (4, 4), each a
    (2 radius + 1)^2 splat, the nearest in front (a z-buffer); ``colours`` (N, 3) uint8, else coloured by depth."""
    height, width = size
    cam = points @ extrinsic[:3, :3].T + extrinsic[:3, 3]
    front = cam[:, 2] > 1e-9
    cam = cam[front]
    uv = cam @ K.T
    u, v = np.rint(uv[:, 0] / uv[:, 2]).astype(np.int64), np.rint(uv[:, 1] / uv[:, 2]).astype(np.int64)
    if colours is None:
        rgb = colorize(cam[:, 2], value_range(cam[:, 2])) if len(cam) else np.zeros((0, 3), np.uint8)
    else:
        rgb = np.asarray(colours)[front]
    image = np.full((height, width, 3), BACKGROUND, np.uint8)
    zbuf = np.full((height, width), np.inf)
    order = np.argsort(-cam[:, 2])  # far first: nearer points overwrite
    for dy in range(-radius, radius + 1):
        for dx in range(-radius, radius + 1):
            x, y = u[order] + dx, v[order] + dy
            inside = (x >= 0) & (x < width) & (y >= 0) & (y < height)
            x, y, z, c = x[inside], y[inside], cam[order, 2][inside], rgb[order][inside]
            closer = z < zbuf[y, x]
            image[y[closer], x[closer]] = c[closer]
            zbuf[y[closer], x[closer]] = z[closer]
    return image


def _titled(image: np.ndarray, title: str) -> np.ndarray:
    band = np.full((18, image.shape[1], 3), 255, np.uint8)
    cv2.putText(band, title[: max(1, image.shape[1] // 7)], (3, 13), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (0, 0, 0), 1,
                cv2.LINE_AA)
    return np.concatenate([band, image], axis=0)


def _row(tiles: Sequence[np.ndarray], gap: int = 4) -> np.ndarray:
    height = max(t.shape[0] for t in tiles)
    padded = [np.pad(t, ((0, height - t.shape[0]), (0, gap), (0, 0)), constant_values=255) for t in tiles]
    return np.concatenate(padded, axis=1)


def cloud_picture(points: np.ndarray, colours: np.ndarray | None,
                  views: Sequence[tuple[str, np.ndarray, np.ndarray, tuple[int, int]]], unit: str) -> np.ndarray:
    """(H', W', 3) uint8: the cloud from each of ``views`` = (title, K, world->camera, (H, W)) side by side, each
    backed off along its axis by a quarter of the cloud's median depth so the whole reconstruction shows."""
    total = len(points)
    points, colours = subsample_points(points, colours, PICTURE_POINTS)
    tiles = []
    for title, K, extrinsic, size in views:
        depth = (points @ extrinsic[:3, :3].T + extrinsic[:3, 3])[:, 2]
        back = extrinsic.copy()
        back[2, 3] += 0.25 * float(np.median(depth[depth > 0])) if (depth > 0).any() else 0.0
        tiles.append(_titled(render_points(points, colours, K, back, size), f"{title} ({total:,} points, {unit})"))
    return _row(tiles)


def contact_sheet(rows: Sequence[tuple[str, np.ndarray, np.ndarray, np.ndarray, tuple[float, float]]], unit: str,
                  width: int = 240, confidence_label: str = "confidence") -> np.ndarray:
    """(H', W', 3) uint8: one row per view = (title, photo (H, W, 3) in [0, 1], depth (H, W), confidence (H, W),
    depth range), each picture scaled to ``width`` px, depth labelled in ``unit``, the confidence by
    ``confidence_label``."""
    lines = []
    for title, photo, depth, confidence, depth_range in rows:
        scale = width / photo.shape[1]
        size = (width, max(1, round(photo.shape[0] * scale)))
        photo8 = (np.clip(cv2.resize(photo, size, interpolation=cv2.INTER_AREA), 0, 1) * 255).astype(np.uint8)
        small = cv2.resize(depth, size, interpolation=cv2.INTER_NEAREST)
        depth_rgb = depth_to_rgb(small, depth_range, mask=small > 0, label=f"depth ({unit})")
        conf_rgb = confidence_to_rgb(cv2.resize(confidence, size, interpolation=cv2.INTER_NEAREST))
        lines.append(_row([_titled(photo8, title), _titled(depth_rgb, f"depth ({unit})"),
                           _titled(conf_rgb, confidence_label)]))
    full = max(line.shape[1] for line in lines)
    return np.concatenate([np.pad(line, ((0, 4), (0, full - line.shape[1]), (0, 0)), constant_values=255)
                           for line in lines], axis=0)
