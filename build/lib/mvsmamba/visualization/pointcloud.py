"""Point clouds for viewers and loggers: points and colours from a PLY file or arrays, subsampled for display."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from mvsmamba.fusion.ply import read_ply


def load_points(ply_path_or_points: str | Path | np.ndarray,
                colours: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray | None]:
    """A PLY file (vertices, optional red/green/blue), points (N, 3) with optional ``colours`` (N, 3) uint8, or
    (N, 6) xyz + rgb -> points (N, 3) float32 and colours (N, 3) uint8 or None."""
    if isinstance(ply_path_or_points, (str, Path)):
        cloud = read_ply(ply_path_or_points)
        return cloud.points.astype(np.float32), cloud.colors
    array = np.asarray(ply_path_or_points, dtype=np.float32)
    if array.ndim != 2 or array.shape[1] not in (3, 6):
        raise ValueError(f"points must be (N, 3) or (N, 6) xyz + rgb, got {array.shape}")
    if array.shape[1] == 6:
        return array[:, :3], array[:, 3:].round().astype(np.uint8)
    return array, None if colours is None else np.asarray(colours, dtype=np.uint8)


def subsample_points(points: np.ndarray, colours: np.ndarray | None, max_points: int,
                     seed: int = 0) -> tuple[np.ndarray, np.ndarray | None]:
    """At most ``max_points`` of (N, 3) points (and their colours): a fixed random subset."""
    if len(points) <= max_points:
        return points, colours
    keep = np.sort(np.random.default_rng(seed).choice(len(points), max_points, replace=False))
    return points[keep], colours[keep] if colours is not None else None
