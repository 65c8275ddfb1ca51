"""Classical stereo as a baseline: OpenCV's semi-global matching (StereoSGBM) on a rectified pair, its disparity as
depth on the reference's pixels, and the comparison metrics "at SGBM's coverage" (both methods on the same pixels).

:func:`sgbm_depth` takes a rectified pair (same K, the source a pure x translation of the reference) and refuses
any other; :func:`rectify_pair` makes one from a nearly parallel rig (OpenCV's stereoRectify) and
:func:`stereo_depth` runs both and maps the depth back onto the reference's own pixel grid, where the network's
depth and the ground truth are.
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from mvsmamba.data.io import MVSDataError

__all__ = ["RectifiedPair", "coverage_metrics", "rectify_pair", "sgbm_depth", "stereo_depth", "sgbm_matcher"]

#: relative tolerance of "same K", "no rotation" and "pure x translation" in :func:`sgbm_depth`
RECTIFIED_TOLERANCE = 1e-4
#: the error thresholds (% of the true depth) of ``prec_<k>pct``
PRECISION_PCT = (1.0, 2.0)


def _gray_u8(image: np.ndarray) -> np.ndarray:
    """(H, W, 3) or (H, W) float in [0, 1] -> (H, W) uint8."""
    image = np.asarray(image, dtype=np.float32)
    if image.ndim == 3:
        image = cv2.cvtColor(np.ascontiguousarray(image), cv2.COLOR_RGB2GRAY)
    return np.clip(np.rint(image * 255), 0, 255).astype(np.uint8)


def sgbm_matcher(width: int, min_disparity: int, num_disparities: int) -> cv2.StereoSGBM:
    """StereoSGBM for a grey image ``width`` pixels wide: the block grows with the image (3 px at 128, 5 at 192-319,
    7 at 320-447, ...), the smoothness penalties are OpenCV's recommended 8 and 32 block areas, a left-right check
    of 1 px, a 10 % uniqueness margin and speckle filtering of blobs under 1/400 of a 128x192 image's area scaled."""
    block = 2 * max(1, int(round(width / 128))) + 1
    return cv2.StereoSGBM_create(minDisparity=int(min_disparity), numDisparities=int(num_disparities),
                                 blockSize=block, P1=8 * block * block, P2=32 * block * block, disp12MaxDiff=1,
                                 uniquenessRatio=10, speckleWindowSize=max(20, width // 3), speckleRange=2,
                                 mode=cv2.STEREO_SGBM_MODE_HH)


def _check_rectified(K_ref, K_src, E_ref, E_src) -> float:
    """The source's x offset in the reference's frame (its signed baseline); MVSDataError unless rectified."""
    relative = E_src @ np.linalg.inv(E_ref)  # reference camera -> source camera
    R, t = relative[:3, :3], relative[:3, 3]
    baseline = -t[0]  # the source's centre, x in the reference's frame (R = I)
    scale = max(abs(float(baseline)), 1e-12)
    if (not np.allclose(K_ref, K_src, rtol=RECTIFIED_TOLERANCE, atol=RECTIFIED_TOLERANCE * abs(K_ref[0, 0]))
            or not np.allclose(R, np.eye(3), atol=RECTIFIED_TOLERANCE)
            or max(abs(t[1]), abs(t[2])) > RECTIFIED_TOLERANCE * scale or abs(baseline) < 1e-12):
        raise MVSDataError("SGBM needs a rectified pair (the same K, the source a pure x translation of the "
                           f"reference); got a relative rotation off by {np.abs(R - np.eye(3)).max():.2g}, translation "
                           f"{np.round(t, 6).tolist()} and K differing by {np.abs(K_ref - K_src).max():.3g} px")
    return float(baseline)


def sgbm_depth(ref_image: np.ndarray, src_image: np.ndarray, K_ref: np.ndarray, K_src: np.ndarray,
               E_ref: np.ndarray, E_src: np.ndarray, depth_range: tuple[float, float]
               ) -> tuple[np.ndarray, np.ndarray]:
    """Depth (H, W) of the reference of a rectified pair by StereoSGBM, in the unit of the translations, and its
    validity mask (H, W) bool. Images (H, W, 3) or (H, W) in [0, 1]; K (3, 3); E world -> camera (4, 4);
    ``depth_range`` (near, far) sets the disparities searched (d = f * b / z). The source may stand on either side.
    """
    baseline = _check_rectified(np.asarray(K_ref, float), np.asarray(K_src, float), np.asarray(E_ref, float),
                                np.asarray(E_src, float))
    left, right = _gray_u8(ref_image), _gray_u8(src_image)
    if baseline < 0:  # the source on the left: mirror both, so that the reference is the left image
        left, right = np.ascontiguousarray(left[:, ::-1]), np.ascontiguousarray(right[:, ::-1])
    focal = float(K_ref[0, 0])
    near, far = (float(v) for v in depth_range)
    width = left.shape[1]
    d_low = max(0, int(np.floor(focal * abs(baseline) / far)) - 1)
    d_high = int(np.ceil(focal * abs(baseline) / near)) + 1
    matcher = sgbm_matcher(width, d_low, 16)
    # OpenCV needs width - (minDisparity + numDisparities) > block / 2, and leaves the image's left
    # minDisparity + numDisparities columns unmatched: search at most half the width (nearer depths are not found)
    room = (min(width - matcher.getBlockSize() // 2 - 1, width // 2) - d_low) // 16 * 16
    count = min(max(16, -(-(d_high - d_low) // 16) * 16), room)
    if count < 16:  # even the far end's disparity leaves no room in the image: nothing to match
        return np.zeros(left.shape, np.float32), np.zeros(left.shape, bool)
    matcher.setNumDisparities(int(count))
    disparity = matcher.compute(left, right).astype(np.float32) / 16.0
    valid = disparity >= max(d_low, 1e-3)
    if baseline < 0:
        disparity, valid = disparity[:, ::-1], valid[:, ::-1]
    depth = np.where(valid, focal * abs(baseline) / np.maximum(disparity, 1e-3), 0.0).astype(np.float32)
    return depth, np.ascontiguousarray(valid)


@dataclass
class RectifiedPair:
    """A rectified pair and the way back: ``rotation`` (3, 3) turns the reference's camera frame into the rectified
    one, ``K`` (3, 3) is the rectified cameras' intrinsics (both), ``extrinsics`` (2, 4, 4) world -> camera."""

    images: tuple[np.ndarray, np.ndarray]
    K: np.ndarray
    extrinsics: np.ndarray
    rotation: np.ndarray
    K_ref: np.ndarray


def rectify_pair(ref_image, src_image, K_ref, K_src, E_ref, E_src) -> RectifiedPair:
    """Rectify a pair whose baseline is mostly horizontal (OpenCV's stereoRectify, no distortion, zero disparity
    at infinity); images (H, W, C) float."""
    height, width = ref_image.shape[:2]
    relative = E_src @ np.linalg.inv(E_ref)
    no_distortion = np.zeros(5)
    R1, R2, P1, P2, *_ = cv2.stereoRectify(K_ref, no_distortion, K_src, no_distortion, (width, height),
                                           np.ascontiguousarray(relative[:3, :3]), relative[:3, 3].reshape(3, 1).copy(),
                                           flags=cv2.CALIB_ZERO_DISPARITY, alpha=-1)
    if abs(P2[1, 3]) > abs(P2[0, 3]):
        raise MVSDataError("the pair's baseline is mostly vertical; SGBM rectification here needs a horizontal one")
    K = P1[:3, :3].copy()
    images = []
    for image, K_view, R_view in ((ref_image, K_ref, R1), (src_image, K_src, R2)):
        map_x, map_y = cv2.initUndistortRectifyMap(K_view, no_distortion, R_view, K, (width, height), cv2.CV_32FC1)
        images.append(cv2.remap(np.ascontiguousarray(image, dtype=np.float32), map_x, map_y, cv2.INTER_LINEAR,
                                borderMode=cv2.BORDER_CONSTANT, borderValue=0))
    extrinsics = []
    for E_view, R_view in ((E_ref, R1), (E_src, R2)):
        rotate = np.eye(4)
        rotate[:3, :3] = R_view
        extrinsics.append(rotate @ E_view)
    # the source's rectified frame differs from the reference's by a pure x translation: make it exact (the
    # residual is stereoRectify's rounding), so that sgbm_depth's check holds
    extrinsics[1] = extrinsics[1].copy()
    extrinsics[1][:3, :3] = extrinsics[0][:3, :3]
    offset = (extrinsics[1] @ np.linalg.inv(extrinsics[0]))[:3, 3]
    extrinsics[1][:3, 3] = extrinsics[0][:3, 3] + np.array([offset[0], 0.0, 0.0])
    return RectifiedPair((images[0], images[1]), K, np.stack(extrinsics), R1, np.asarray(K_ref, float))


def _to_reference(pair: RectifiedPair, depth: np.ndarray, valid: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Rectified-reference depth (H, W) -> the reference's own pixels: each pixel's ray, rotated into the rectified
    frame, samples the nearest rectified pixel (no blending across edges); z = z_rect / (R1 K^-1 [u, v, 1]).z."""
    height, width = depth.shape
    v, u = np.mgrid[0:height, 0:width].astype(np.float64)
    rays = np.stack([u, v, np.ones_like(u)], -1) @ np.linalg.inv(pair.K_ref).T
    rotated = rays @ pair.rotation.T
    pixels = rotated @ pair.K.T
    map_x = (pixels[..., 0] / pixels[..., 2]).astype(np.float32)
    map_y = (pixels[..., 1] / pixels[..., 2]).astype(np.float32)
    z_rect = cv2.remap(depth.astype(np.float32), map_x, map_y, cv2.INTER_NEAREST, borderMode=cv2.BORDER_CONSTANT,
                       borderValue=0)
    seen = cv2.remap(valid.astype(np.uint8), map_x, map_y, cv2.INTER_NEAREST, borderMode=cv2.BORDER_CONSTANT,
                     borderValue=0) > 0
    z = np.where(seen, z_rect / rotated[..., 2], 0.0).astype(np.float32)
    return z, seen & (z > 0)


def stereo_depth(ref_image, src_image, K_ref, K_src, E_ref, E_src, depth_range) -> tuple[np.ndarray, np.ndarray]:
    """SGBM depth (H, W) and validity (H, W) on the reference's pixels for a nearly parallel pair (rectified
    first; :func:`rectify_pair`)."""
    pair = rectify_pair(ref_image, src_image, np.asarray(K_ref, float), np.asarray(K_src, float),
                        np.asarray(E_ref, float), np.asarray(E_src, float))
    depth, valid = sgbm_depth(*pair.images, pair.K, pair.K, pair.extrinsics[0], pair.extrinsics[1], depth_range)
    return _to_reference(pair, depth, valid)


def coverage_metrics(depth: np.ndarray, depth_gt: np.ndarray, mask: np.ndarray) -> dict[str, float]:
    """Errors over the pixels of ``mask`` (any shape, bool): ``mae`` (mean |error|, the depth's unit), the scale-free
    ``rel_mae`` (mean |error| / true depth, %),
    ``median_rel`` (its median, %), ``prec_<k>pct`` (% of the pixels within k % of the true depth) and ``pixels``.
    Passing the ground-truth mask AND SGBM's validity gives a method's figures "at SGBM's coverage"."""
    mask = np.asarray(mask, bool)
    error = np.abs(np.asarray(depth, np.float64)[mask] - depth_gt[mask])
    relative = 100.0 * error / depth_gt[mask]
    if relative.size == 0:
        return {"mae": float("nan"), "rel_mae": float("nan"), "median_rel": float("nan"), "pixels": 0,
                **{f"prec_{k:g}pct": float("nan") for k in PRECISION_PCT}}
    return {"mae": float(error.mean()), "rel_mae": float(relative.mean()), "median_rel": float(np.median(relative)),
            "pixels": int(relative.size),
            **{f"prec_{k:g}pct": float(100.0 * (relative <= k).mean()) for k in PRECISION_PCT}}


def most_confident(confidence: np.ndarray, mask: np.ndarray, count: int) -> np.ndarray:
    """Bool array like ``mask``: its ``count`` pixels of the highest ``confidence`` (ties: the earlier pixel), for a
    method's figures at another's coverage on pixels it chooses itself."""
    mask = np.asarray(mask, bool)
    chosen = np.zeros(mask.size, bool)
    candidates = np.flatnonzero(mask.ravel())
    order = np.argsort(-np.asarray(confidence, np.float64).ravel()[candidates], kind="stable")
    chosen[candidates[order[:max(0, int(count))]]] = True
    return chosen.reshape(mask.shape)

