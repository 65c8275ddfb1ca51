"""The Tanks-and-Temples toolbox's first step: align a reconstruction's camera trajectory to the reference's.

A ``.log`` trajectory holds per camera a line of three integers and its 4x4 camera-to-world pose (four lines). The
reconstruction's cameras are paired with the reference's (``{scene}_COLMAP_SfM.log``, in the COLMAP frame, moved to
the GT frame by ``_trans.txt``) by index, and a similarity is fitted to the camera centres by RANSAC as the
toolbox does (open3d 0.9's correspondence RANSAC): 100000 draws of 6 pairs with replacement, Umeyama with scale on
each, a pair is an inlier when its centres end closer than 0.2 (GT units), the draw with most inliers wins (ties:
lower inlier RMSE; the first of equal ones). Our draws are seeded, the toolbox's are not; with trajectories that
agree up to a few wrong cameras every all-inlier draw gives the same similarity, so the seed does not matter.
A trajectory of more than 1600 cameras (every frame of the video) is first reduced to the reference's frames by
``{scene}_mapping_reference.txt``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from mvsmamba.data.io import MVSDataError

__all__ = ["read_log", "read_mapping", "fit_similarities", "align_trajectory"]

PathLike = str | Path

RANSAC_DRAWS, RANSAC_SAMPLE, RANSAC_INLIER_DISTANCE = 100_000, 6, 0.2
MAPPED_ABOVE = 1600  # a trajectory longer than this is every video frame: reduce it by the mapping file
_BATCH = 5000  # draws evaluated together (memory: batch x cameras x 3 doubles)


def read_log(path: PathLike) -> np.ndarray:
    """Camera-to-world poses (N, 4, 4) of a ``.log`` trajectory."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: camera trajectory (.log) not found")
    lines = [line.split() for line in path.read_text().splitlines() if line.strip()]
    if not lines or len(lines) % 5:
        raise MVSDataError(f"{path}: a .log trajectory is blocks of 5 lines (an index line, a 4x4 pose); "
                           f"got {len(lines)} non-empty lines")
    try:
        poses = np.array([[[float(v) for v in row] for row in lines[i + 1:i + 5]] for i in range(0, len(lines), 5)])
    except ValueError as err:
        raise MVSDataError(f"{path}: not a .log trajectory ({err})") from None
    if poses.shape[1:] != (4, 4) or not np.isfinite(poses).all():
        raise MVSDataError(f"{path}: each pose of a .log trajectory must be 4 rows of 4 finite numbers")
    return poses


def read_mapping(path: PathLike) -> np.ndarray:
    """0-based frame indices (K,) of a ``_mapping_reference.txt``: the video frames of the K reference cameras
    (its lines: K, the frame count, then per camera ``reference_index frame_number`` with 1-based frames)."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: frame mapping not found (needed for a trajectory of more than "
                                f"{MAPPED_ABOVE} cameras)")
    try:
        rows = [line.split() for line in path.read_text().splitlines() if line.strip()]
        count = int(rows[0][0])
        frames = np.array([int(row[1]) - 1 for row in rows[2:2 + count]])
    except (ValueError, IndexError) as err:
        raise MVSDataError(f"{path}: not a frame mapping ({type(err).__name__}: {err})") from None
    if len(frames) != count:
        raise MVSDataError(f"{path}: says {count} cameras but lists {len(frames)}")
    return frames


def fit_similarities(source: np.ndarray, target: np.ndarray, with_scaling: bool = True) -> np.ndarray:
    """4x4 similarities (B, 4, 4) minimising sum |c R s + t - target|^2 over each batch of paired points
    source, target (B, K, 3) (Umeyama, as Eigen's umeyama: a reflection is turned into a rotation by flipping the
    last singular direction; c = 1 without scaling)."""
    mu_s, mu_t = source.mean(1, keepdims=True), target.mean(1, keepdims=True)
    centred = source - mu_s
    u, singular, vt = np.linalg.svd(np.matmul(centred.transpose(0, 2, 1), target - mu_t))
    flip = np.ones_like(singular)
    flip[:, 2] = np.where(np.linalg.det(u) * np.linalg.det(vt) < 0, -1.0, 1.0)
    rotation = np.matmul(vt.transpose(0, 2, 1) * flip[:, None, :], u.transpose(0, 2, 1))  # V diag(flip) U^T
    if with_scaling:
        with np.errstate(divide="ignore", invalid="ignore"):
            scale = (singular * flip).sum(1) / (centred ** 2).sum((1, 2))
    else:
        scale = np.ones(len(source))
    matrices = np.tile(np.eye(4), (len(source), 1, 1))
    matrices[:, :3, :3] = scale[:, None, None] * rotation
    matrices[:, :3, 3] = mu_t[:, 0] - np.matmul(matrices[:, :3, :3], mu_s[:, 0, :, None])[..., 0]
    return matrices


def align_trajectory(poses: np.ndarray, reference: np.ndarray, gt_trans: np.ndarray,
                     mapping: np.ndarray | None = None, seed: int = 0) -> np.ndarray:
    """4x4 similarity taking the frame of the reconstruction's cameras ``poses`` (N, 4, 4) to the GT frame, from
    the reference cameras ``reference`` (M, 4, 4, COLMAP frame) and ``gt_trans`` (COLMAP to GT). ``mapping``
    (M,): the frames of ``poses`` that are the reference's cameras (required when N > 1600)."""
    if len(poses) > MAPPED_ABOVE:
        if mapping is None:
            raise MVSDataError(f"a trajectory of {len(poses)} cameras needs the frame mapping")
        if mapping.max() >= len(poses) or mapping.min() < 0:
            raise MVSDataError(f"the frame mapping names frame {mapping.max() + 1} of a {len(poses)}-frame trajectory")
        poses = poses[mapping]
    source = poses[:, :3, 3]
    target = reference[:, :3, 3] @ gt_trans[:3, :3].T + gt_trans[:3, 3]
    if len(source) != len(target):
        raise MVSDataError(f"the trajectory has {len(source)} cameras, the reference {len(target)}: they are "
                           f"paired by index, so they must be the same cameras")
    if len(source) < RANSAC_SAMPLE:
        raise MVSDataError(f"the trajectory alignment needs at least {RANSAC_SAMPLE} cameras, got {len(source)}")
    rng = np.random.default_rng(seed)
    best, best_key = None, (0.0, -np.inf)  # (fitness, -rmse): more inliers, then lower RMSE, wins
    for start in range(0, RANSAC_DRAWS, _BATCH):
        draws = rng.integers(0, len(source), (min(_BATCH, RANSAC_DRAWS - start), RANSAC_SAMPLE))
        matrices = fit_similarities(source[draws], target[draws])
        error = np.matmul(source, matrices[:, :3, :3].transpose(0, 2, 1)) + matrices[:, None, :3, 3] - target
        dist2 = (error ** 2).sum(2)
        inlier = dist2 < RANSAC_INLIER_DISTANCE ** 2  # NaN (a degenerate draw) is no inlier
        count = inlier.sum(1)
        rmse = np.sqrt(np.where(inlier, dist2, 0.0).sum(1) / np.maximum(count, 1))
        fitness = count / len(source)
        order = np.lexsort((rmse, -fitness))[0]  # first of the best in this batch
        if count[order] and (fitness[order], -rmse[order]) > best_key:
            best, best_key = matrices[order], (fitness[order], -rmse[order])
    if best is None:
        raise MVSDataError("the trajectory alignment found no pair of cameras within "
                           f"{RANSAC_INLIER_DISTANCE} of the reference's: are these the scene's cameras?")
    return best
