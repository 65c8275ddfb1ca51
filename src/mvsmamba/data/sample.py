"""The sample every data set yields (:class:`Sample`, built by :func:`make_sample` alone) and the pieces it is made
of: per-stage cameras, multi-scale maps, the size rule, camera scaling on resize, view selection.

Stages follow the cascade: ``stage1`` is 1/8 of the image size (coarsest), ``stage2`` 1/4, ``stage3`` 1/2,
``stage4`` full size (:mod:`mvsmamba.utils.stages`, shared with the network, re-exported here). The contract is
written out in docs/architecture.md; a reader of a layout is a :class:`mvsmamba.data.layout.LayoutReader`.
"""

from __future__ import annotations

from typing import Any, Sequence, TypedDict

import cv2
import numpy as np
import torch

from mvsmamba.data.io import MVSDataError
from mvsmamba.utils.stages import SIZE_MULTIPLE, STAGE_SCALES, STAGES, stage_size

__all__ = ["STAGES", "STAGE_SCALES", "SIZE_MULTIPLE", "RESIZE_CONVENTIONS", "Sample", "Batch", "make_sample",
           "stage_intrinsics", "build_proj_matrices", "multiscale", "check_image_size", "resized_intrinsics"]


def stage_intrinsics(K_full: np.ndarray) -> dict[str, np.ndarray]:
    """K (3, 3) at full image size -> {stage: K (3, 3)} with the first two rows scaled by the stage's factor."""
    K_full = np.asarray(K_full, dtype=np.float64)
    out = {}
    for stage, s in STAGE_SCALES.items():
        K = K_full.copy()
        K[:2] *= s
        out[stage] = K
    return out


def _scaled_by_ratio(K: np.ndarray, sx: float, sy: float) -> np.ndarray:
    K = K.copy()
    K[0] *= sx
    K[1] *= sy
    return K


def _scaled_about_pixel_centres(K: np.ndarray, sx: float, sy: float) -> np.ndarray:
    # a pixel centre at u maps to (u + 0.5) * s - 0.5 when the image is resampled by s (centres at integers)
    K = _scaled_by_ratio(K, sx, sy)
    K[0, 2] += 0.5 * sx - 0.5
    K[1, 2] += 0.5 * sy - 0.5
    return K


#: how K follows an image resized by (sx, sy) = (new_w / w, new_h / h):
#: "authors" scales the first two rows by the ratios (MVSNet's and the MVSMamba authors' test loaders; off by
#: 0.5 (1 - s) px from the exact mapping, about 0.16 px for DTU's 1600x1200 -> 1152x832); "exact" maps pixel
#: centres (cx' = (cx + 0.5) sx - 0.5)
RESIZE_CONVENTIONS = {"authors": _scaled_by_ratio, "exact": _scaled_about_pixel_centres}


def resized_intrinsics(K: np.ndarray, size: tuple[int, int], new_size: tuple[int, int],
                       convention: str) -> np.ndarray:
    """K (3, 3) of an image of ``size`` (H, W), pixel centres at integers -> K of the image resized to
    ``new_size`` (H, W), by ``convention`` (:data:`RESIZE_CONVENTIONS`)."""
    if convention not in RESIZE_CONVENTIONS:
        raise ValueError(f"convention must be one of {sorted(RESIZE_CONVENTIONS)}, got {convention!r}")
    return RESIZE_CONVENTIONS[convention](np.asarray(K, dtype=np.float64), new_size[1] / size[1],
                                          new_size[0] / size[0])


def build_proj_matrices(extrinsics, K_full) -> dict[str, torch.Tensor]:
    """Extrinsics (V, 4, 4) world->camera and full-size K (V, 3, 3) -> {stage: float32 tensor (V, 2, 4, 4)}.

    ``[:, 0]`` is the extrinsic; ``[:, 1]`` holds the stage's K in its top-left 3x3, zeros elsewhere except
    ``[:, 1, 3, 3] = 1``, so that ``[:, 1]`` is an invertible homogeneous matrix (warping code reads only the 3x3).
    """
    E = torch.as_tensor(np.asarray(extrinsics), dtype=torch.float64)
    K = torch.as_tensor(np.asarray(K_full), dtype=torch.float64)
    if E.ndim != 3 or E.shape[1:] != (4, 4) or K.shape != (E.shape[0], 3, 3):
        raise ValueError(f"expected extrinsics (V, 4, 4) and K (V, 3, 3), got {tuple(E.shape)} and {tuple(K.shape)}")
    out = {}
    for stage, s in STAGE_SCALES.items():
        proj = torch.zeros(E.shape[0], 2, 4, 4, dtype=torch.float64)
        proj[:, 0] = E
        proj[:, 1, :3, :3] = K
        proj[:, 1, :2, :3] *= s
        proj[:, 1, 3, 3] = 1.0
        out[stage] = proj.float()
    return out


def multiscale(x: np.ndarray) -> dict[str, np.ndarray]:
    """Depth or mask (H, W) -> {stage: (H*s, W*s)} by nearest downsampling, as cv2.resize(INTER_NEAREST)
    to (W // 8, H // 8), (W // 4, H // 4), (W // 2, H // 2); ``stage4`` is a copy of ``x``."""
    x = np.asarray(x)
    h, w = x.shape[:2]
    return {stage: (cv2.resize(x, stage_size(h, w, stage)[::-1], interpolation=cv2.INTER_NEAREST) if s < 1
                    else x.copy())
            for stage, s in STAGE_SCALES.items()}


class _SampleKeys(TypedDict):
    """The keys every sample carries (:class:`Sample`)."""

    imgs: torch.Tensor
    proj_matrices: dict[str, torch.Tensor]
    depth_values: torch.Tensor
    scan: str
    ref_view: int
    src_views: torch.Tensor
    filename: str


class Sample(_SampleKeys, total=False):
    """One multi-view sample, reference view first (V views, H x W pixels, multiples of :data:`SIZE_MULTIPLE`;
    stage s of :data:`STAGES` at :data:`STAGE_SCALES` [s] of H x W: H_s x W_s).

    Always: ``imgs`` float32 (V, 3, H, W) in [0, 1]; ``proj_matrices`` {stage: float32 (V, 2, 4, 4)}, ``[:, 0]``
    world -> camera, ``[:, 1, :3, :3]`` K at the stage's size, ``[:, 1, 3, 3] = 1``; ``depth_values`` float32 (2,)
    [near, far] in the cameras' unit (mm on DTU); ``scan`` str; ``ref_view`` int; ``src_views`` int64 (V - 1,);
    ``filename`` "{scan}/{}/{ref:08d}" (format with a folder name, e.g. "depth_est"). With ground truth:
    ``depth`` {stage: float32 (H_s, W_s)} in the same unit, 0 where unknown, and ``mask`` {stage: float32
    (H_s, W_s)} 1 where the depth counts. Layout extras (:data:`SAMPLE_EXTRAS`): ``light`` int (DTU),
    ``depth_scale`` float (BlendedMVS: the factor that took the files' depth to the sample's unit),
    ``image_name`` str (COLMAP), ``image_size`` int64 (2,), the (H, W) of the photo's pixels at the top-left of a
    padded image, and ``depth_unit`` str (COLMAP: "scene units" unless scaled).
    """

    depth: dict[str, torch.Tensor]
    mask: dict[str, torch.Tensor]
    light: int
    depth_scale: float
    image_name: str
    image_size: torch.Tensor
    depth_unit: str


class _BatchKeys(TypedDict):
    """The keys every batch carries (:class:`Batch`)."""

    imgs: torch.Tensor
    proj_matrices: dict[str, torch.Tensor]
    depth_values: torch.Tensor
    scan: list[str]
    ref_view: torch.Tensor
    src_views: torch.Tensor
    filename: list[str]


class Batch(_BatchKeys, total=False):
    """``default_collate`` of B :class:`Sample` s (the data module's ``collate_skipping``): every tensor gains a
    leading B, numbers become tensors (B,), strings lists of B.

    ``imgs`` float32 (B, V, 3, H, W) in [0, 1]; ``proj_matrices`` {stage: float32 (B, V, 2, 4, 4)};
    ``depth_values`` float32 (B, 2) [near, far]; ``scan`` and ``filename`` list[str]; ``ref_view`` int64 (B,);
    ``src_views`` int64 (B, V - 1). With ground truth: ``depth`` and ``mask`` {stage: float32 (B, H_s, W_s)}.
    Extras: ``light`` int64 (B,), ``depth_scale`` float64 (B,), ``image_name`` and ``depth_unit`` list[str],
    ``image_size`` int64 (B, 2). ``bad_samples`` list[str]: the messages of the samples left out for broken files
    (``skip_bad_samples``); a batch of broken samples only holds nothing else.
    """

    depth: dict[str, torch.Tensor]
    mask: dict[str, torch.Tensor]
    light: torch.Tensor
    depth_scale: torch.Tensor
    image_name: list[str]
    image_size: torch.Tensor
    depth_unit: list[str]
    bad_samples: list[str]


#: the layout-specific keys a sample may carry besides the contract's
SAMPLE_EXTRAS = ("light", "depth_scale", "image_name", "image_size", "depth_unit")


def _stage_maps(x: np.ndarray) -> dict[str, torch.Tensor]:
    return {k: torch.from_numpy(np.ascontiguousarray(v, dtype=np.float32)) for k, v in multiscale(x).items()}


def make_sample(imgs: Sequence[torch.Tensor] | torch.Tensor, extrinsics: np.ndarray, intrinsics: np.ndarray,
                depth_range: tuple[float, float], scan: str, ref_view: int, src_views: Sequence[int],
                depth: np.ndarray | None = None, mask: np.ndarray | None = None, source: str = "sample",
                **extras: Any) -> Sample:
    """The :class:`Sample` of views ``imgs`` ((3, H, W) each, or (V, 3, H, W)), their world -> camera
    ``extrinsics`` (V, 4, 4) and full-size ``intrinsics`` (V, 3, 3), the reference's ``depth_range`` and, with
    ground truth, its ``depth`` and ``mask`` (H, W) maps; checked here, for every data set (``source`` names the
    sample in errors)."""
    imgs = torch.stack(list(imgs)) if not isinstance(imgs, torch.Tensor) else imgs
    views = 1 + len(src_views)
    if imgs.dim() != 4 or imgs.shape[:2] != (views, 3) or imgs.dtype != torch.float32:
        raise MVSDataError(f"{source}: images must be float32 ({views}, 3, H, W), got {tuple(imgs.shape)} "
                           f"{imgs.dtype}")
    height, width = imgs.shape[2:]
    check_image_size(height, width, source)
    near, far = (float(v) for v in depth_range)
    if not (np.isfinite(near) and np.isfinite(far) and 0 < near < far):
        raise MVSDataError(f"{source}: depth range [{near:g}, {far:g}] must satisfy 0 < min < max")
    unknown = set(extras) - set(SAMPLE_EXTRAS)
    if unknown:
        raise ValueError(f"make_sample: unknown sample keys {sorted(unknown)} (known extras: {SAMPLE_EXTRAS})")
    sample: Sample = {
        "imgs": imgs.contiguous(),
        "proj_matrices": build_proj_matrices(np.asarray(extrinsics), np.asarray(intrinsics)),
        "depth_values": torch.tensor([near, far], dtype=torch.float32),
        "scan": scan,
        "ref_view": int(ref_view),
        "src_views": torch.tensor([int(v) for v in src_views], dtype=torch.long),
        "filename": f"{scan}/{{}}/{int(ref_view):08d}",
    }
    for name, value in (("depth", depth), ("mask", mask)):
        if value is None:
            continue
        if value.shape != (height, width):
            raise MVSDataError(f"{source}: the {name} map is {value.shape[1]}x{value.shape[0]}, the images "
                               f"{width}x{height}")
        sample[name] = _stage_maps(value)
    sample.update(extras)
    return sample


def check_image_size(height: int, width: int, source: str) -> None:
    """Raise MVSDataError unless ``height`` and ``width`` are multiples of :data:`SIZE_MULTIPLE` (64)."""
    if height % SIZE_MULTIPLE or width % SIZE_MULTIPLE:
        raise MVSDataError(f"{source}: image size {width}x{height} (WxH) is not a multiple of {SIZE_MULTIPLE} "
                           f"(the coarsest stage is 1/8 and its regularizer has three stride-2 levels)")


def view_pair_score(theta_deg: np.ndarray, theta0: float = 5.0, sigma_below: float = 1.0,
                    sigma_above: float = 10.0) -> np.ndarray:
    """MVSNet's (colmap2mvsnet's) score of one shared point seen under triangulation angle theta (degrees):
    exp(-(theta - theta0)^2 / (2 sigma^2)), sigma = sigma_below if theta <= theta0 else sigma_above."""
    sigma = np.where(theta_deg <= theta0, sigma_below, sigma_above)
    return np.exp(-((theta_deg - theta0) ** 2) / (2 * sigma ** 2))


def best_sources(scores: np.ndarray, n_sources: int) -> list[tuple[int, list[tuple[int, float]]]]:
    """pair.txt entries from a (V, V) score matrix: the ``n_sources`` best sources of every view, best first
    (ties by view id)."""
    pairs = []
    for i, row in enumerate(scores):
        order = sorted((j for j in range(len(row)) if j != i), key=lambda j: (-row[j], j))[:n_sources]
        pairs.append((i, [(j, float(row[j])) for j in order]))
    return pairs
