"""Point-set operations shared by the DTU and Tanks-and-Temples evaluations (scipy cKDTree, all cores)."""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

__all__ = ["nearest_distances", "greedy_downsample", "voxel_downsample"]


def nearest_distances(query: np.ndarray, target: np.ndarray) -> np.ndarray:
    """Distance (N,) from each query point (N, 3) to its nearest target point (M, 3); inf if there are none."""
    if len(target) == 0:
        return np.full(len(query), np.inf)
    if len(query) == 0:
        return np.zeros(0)
    dist, _ = cKDTree(target).query(query, k=1, workers=-1)
    return dist


def _first_independent_set(n: int, pairs: np.ndarray) -> np.ndarray:
    """Keep mask (n,) of the greedy pass in index order over the graph ``pairs`` (E, 2), i < j: a point is kept
    unless an earlier kept point is a neighbour. Computed in parallel rounds (a point whose earlier neighbours are
    all decided is decided at once), which gives exactly the sequential result in O(log^2 n) rounds for random
    orders."""
    undecided = np.ones(n, dtype=bool)
    kept = np.zeros(n, dtype=bool)
    while undecided.any():
        waiting = np.zeros(n, dtype=bool)
        waiting[pairs[:, 1]] = True  # has an undecided earlier neighbour (pairs holds undecided ends only)
        roots = undecided & ~waiting
        kept |= roots
        undecided &= ~roots
        undecided[pairs[roots[pairs[:, 0]], 1]] = False
        pairs = pairs[undecided[pairs[:, 0]] & undecided[pairs[:, 1]]]
    return kept


def greedy_downsample(points: np.ndarray, min_dist: float, seed: int = 0, chunks: int = 8) -> np.ndarray:
    """Indices of the points (N, 3) that the MATLAB/DTUeval greedy reduction keeps: visit the points in a random
    order (seeded) and drop every later point within ``min_dist`` of a kept one. No two kept points are closer
    than ``min_dist``. The order is split into ``chunks``; each is reduced against the kept points of the earlier
    chunks, then within itself, so memory stays bounded by the neighbour pairs of one chunk."""
    n = len(points)
    order = np.random.default_rng(seed).permutation(n)
    ordered = np.asarray(points, dtype=np.float64)[order]
    removed = np.zeros(n, dtype=bool)
    kept = np.zeros(n, dtype=bool)
    bounds = np.linspace(0, n, max(1, min(chunks, n)) + 1).astype(int)
    for start, stop in zip(bounds[:-1], bounds[1:]):
        candidates = np.arange(start, stop)[~removed[start:stop]]
        if not len(candidates):
            continue
        pairs = cKDTree(ordered[candidates]).query_pairs(min_dist, output_type="ndarray")
        pairs = np.sort(pairs, axis=1) if len(pairs) else np.zeros((0, 2), dtype=np.int64)
        chosen = candidates[_first_independent_set(len(candidates), pairs)]
        kept[chosen] = True
        later = np.arange(stop, n)[~removed[stop:]]
        if len(later):
            dist, _ = cKDTree(ordered[chosen]).query(ordered[later], k=1, distance_upper_bound=min_dist, workers=-1)
            removed[later[dist <= min_dist]] = True
    return np.sort(order[kept])


def voxel_downsample(points: np.ndarray, voxel: float) -> np.ndarray:
    """Mean point (M, 3) of the points (N, 3) in each occupied cube of side ``voxel``; the grid starts half a
    voxel below the minimum, as open3d's voxel_down_sample does."""
    if len(points) == 0:
        return np.zeros((0, 3))
    cells = np.floor((points - (points.min(0) - voxel / 2)) / voxel).astype(np.int64)
    keys = np.ravel_multi_index(cells.T, tuple(cells.max(0) + 1))  # one int per cell: a 1-D unique is fast
    _, inverse, counts = np.unique(keys, return_inverse=True, return_counts=True)
    sums = np.stack([np.bincount(inverse, weights=points[:, k], minlength=len(counts)) for k in range(3)], 1)
    return sums / counts[:, None]
