"""The geometric check shared by every fusion, and the fusion loop built on it.

For a reference depth map and a stack of S source depth maps: back-project the reference pixels, project them into
each source, sample the source depth bilinearly there, back-project that and project it into the reference again.
``dist`` is the distance (px) between the pixel and its re-projection, ``depth_diff`` the absolute difference
between the reference depth and the re-projected depth (scene units, mm on DTU). All sources of a reference are
handled in one batched call (chunks of ``source_chunk`` sources bound the memory); tensors stay on their device.

Pixel coordinates: integers are pixel centres (as cv2.remap and the MVSNet fusion scripts use them).
"""

from __future__ import annotations

import logging
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F

from mvsmamba.utils.progress import LoopProgress

__all__ = ["FusionView", "FusedCloud", "Reprojection", "reproject", "backproject", "ConsistencyFusion"]

log = logging.getLogger(__name__)
#: reference views from which fusion shows its progress (a bar on a terminal, a log line at every tenth otherwise)
PROGRESS_FROM = 10


@dataclass
class FusionView:
    """One view's network output and camera: ``depth`` (H, W) (0 = none), ``confidence`` (H, W) in [0, 1] (the
    value the fusion thresholds), ``intrinsic`` K (3, 3) at the depth map's resolution, ``extrinsic`` (4, 4)
    world->camera, ``image`` (H, W, 3) RGB in [0, 1] or uint8 (the points' colours; optional)."""

    depth: torch.Tensor
    confidence: torch.Tensor
    intrinsic: torch.Tensor
    extrinsic: torch.Tensor
    image: torch.Tensor | None = None


@dataclass
class FusedCloud:
    """``points`` (N, 3) float32 world coordinates, ``colors`` (N, 3) uint8, ``counts`` {ref view: points}."""

    points: np.ndarray
    colors: np.ndarray
    counts: dict[int, int]


@dataclass
class Reprojection:
    """Per source (S, H, W): ``dist`` re-projection error (px), ``depth_diff`` |re-projected - reference depth|,
    ``depth`` the re-projected depth; ``dist`` and ``depth_diff`` are inf where the check cannot be made
    (no reference depth, behind the source camera, outside the source image, or a bilinear sample that touches
    a pixel without depth)."""

    dist: torch.Tensor
    depth_diff: torch.Tensor
    depth: torch.Tensor


def _pixels(height: int, width: int, like: torch.Tensor) -> torch.Tensor:
    """Homogeneous pixel coordinates (3, H*W) with integer pixel centres."""
    ys, xs = torch.meshgrid(torch.arange(height, dtype=like.dtype, device=like.device),
                            torch.arange(width, dtype=like.dtype, device=like.device), indexing="ij")
    return torch.stack([xs.reshape(-1), ys.reshape(-1), torch.ones_like(xs).reshape(-1)])


def backproject(depth: torch.Tensor, intrinsic: torch.Tensor, extrinsic: torch.Tensor) -> torch.Tensor:
    """World points (H, W, 3) of the depth map (H, W) seen by the camera K (3, 3), world->camera E (4, 4)."""
    height, width = depth.shape
    cam = torch.linalg.solve(intrinsic, _pixels(height, width, depth)) * depth.reshape(1, -1)
    R, t = extrinsic[:3, :3], extrinsic[:3, 3:]
    return (R.transpose(0, 1) @ (cam - t)).transpose(0, 1).reshape(height, width, 3)


def _project(K: torch.Tensor, cam: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Pixel coordinates u, v (S, P) of camera points ``cam`` (S, 3, P) under K (S, 3, 3) (z clamped off 0)."""
    z = cam[:, 2]
    z = torch.where(z.abs() > 1e-12, z, torch.full_like(z, 1e-12))
    x, y = cam[:, 0] / z, cam[:, 1] / z
    K = K[:, :, :, None]
    return K[:, 0, 0] * x + K[:, 0, 1] * y + K[:, 0, 2], K[:, 1, 1] * y + K[:, 1, 2]


def _unproject(K: torch.Tensor, u: torch.Tensor, v: torch.Tensor, depth: torch.Tensor) -> torch.Tensor:
    """Camera points (S, 3, P) of pixels u, v (S, P) at ``depth`` (S, P) under K (S, 3, 3)."""
    K = K[:, :, :, None]
    y = (v - K[:, 1, 2]) / K[:, 1, 1]
    x = (u - K[:, 0, 2] - K[:, 0, 1] * y) / K[:, 0, 0]
    return torch.stack([x * depth, y * depth, depth], 1)


def reproject(depth_ref: torch.Tensor, K_ref: torch.Tensor, E_ref: torch.Tensor,
              depth_src: torch.Tensor, K_src: torch.Tensor, E_src: torch.Tensor) -> Reprojection:
    """Round trip reference -> sources -> reference: ``depth_ref`` (H, W), ``K_ref`` (3, 3), ``E_ref`` (4, 4);
    ``depth_src`` (S, Hs, Ws), ``K_src`` (S, 3, 3), ``E_src`` (S, 4, 4). Returns (S, H, W) maps."""
    height, width = depth_ref.shape
    n_src, src_h, src_w = depth_src.shape
    pix = _pixels(height, width, depth_ref)                                          # (3, P)
    d_ref = depth_ref.reshape(1, -1)
    ref_cam = _unproject(K_ref[None], pix[None, 0], pix[None, 1], d_ref)              # (1, 3, P)
    ref_to_src = E_src @ torch.linalg.inv(E_ref)                                     # (S, 4, 4)
    src_cam = ref_to_src[:, :3, :3] @ ref_cam + ref_to_src[:, :3, 3:]                # (S, 3, P)
    u, v = _project(K_src, src_cam)                                                  # (S, P)
    grid = torch.stack([2 * u / max(src_w - 1, 1) - 1, 2 * v / max(src_h - 1, 1) - 1], -1)
    # depth and its validity sampled together: a sample touching a hole or leaving the image (zero padding) is
    # not used
    depth_and_valid = torch.stack([depth_src, (depth_src > 0).to(depth_src.dtype)], 1)
    samples = F.grid_sample(depth_and_valid, grid[:, None], mode="bilinear", padding_mode="zeros",
                            align_corners=True)[:, :, 0]                            # (S, 2, P)
    sampled, support = samples[:, 0], samples[:, 1]
    src_to_ref = torch.linalg.inv(ref_to_src)
    ref_back = src_to_ref[:, :3, :3] @ _unproject(K_src, u, v, sampled) + src_to_ref[:, :3, 3:]
    back_u, back_v = _project(K_ref[None], ref_back)
    back_z = ref_back[:, 2]
    dist = torch.hypot(back_u - pix[0], back_v - pix[1])
    diff = (back_z - d_ref).abs()
    ok = (d_ref > 0) & (src_cam[:, 2] > 0) & (support > 1 - 1e-6) & (sampled > 0) & (back_z > 0)
    inf = torch.full_like(dist, float("inf"))
    shape = (n_src, height, width)
    return Reprojection(torch.where(ok, dist, inf).reshape(shape), torch.where(ok, diff, inf).reshape(shape),
                        torch.where(ok, back_z, torch.zeros_like(back_z)).reshape(shape))


def _colors(image: torch.Tensor | None, shape: tuple[int, int], mask: torch.Tensor) -> np.ndarray:
    if image is None:
        return np.zeros((int(mask.sum()), 3), dtype=np.uint8)
    if tuple(image.shape[:2]) != shape:
        raise ValueError(f"image of shape {tuple(image.shape)} does not match the depth map {shape}")
    pixels = image[mask]
    if pixels.dtype != torch.uint8:
        pixels = (pixels.float() * 255).round().clamp(0, 255).to(torch.uint8)
    return pixels.cpu().numpy()


class ConsistencyFusion:
    """Fusion by geometric consistency. Levels l = 0 .. n_levels - 1 have growing tolerances, so a source that
    agrees with a pixel at level l agrees at every later level: subclasses give the first level at which each
    source agrees (:meth:`agreement_level`) and say which per-level counts of agreeing sources keep a pixel
    (:meth:`keep`). The sources agreeing at the last level are averaged with the reference depth; points are
    un-projected with the reference camera.

    ``confidence_threshold``: a pixel needs confidence > this. ``keep_reference_above``: where the confidence
    exceeds it, the reference depth is kept instead of the average (None: always average).
    ``confidence``: which confidence the view carries, "final" (last stage) or "stage_product" (all stages
    multiplied; read by :func:`mvsmamba.fusion.scan.fuse_scan`). ``source_chunk``: sources per batched check.
    """

    method = "consistency"
    n_levels = 1

    def __init__(self, confidence_threshold: float, keep_reference_above: float | None = None,
                 confidence: str = "final", source_chunk: int = 4):
        self.confidence_threshold = float(confidence_threshold)
        self.keep_reference_above = None if keep_reference_above is None else float(keep_reference_above)
        self.confidence = str(confidence)
        self.source_chunk = int(source_chunk)

    # ---- the rule (subclasses)

    def agreement_level(self, rep: Reprojection, depth_ref: torch.Tensor) -> torch.Tensor:
        """(S, H, W) int64: the first level at which source s agrees with the pixel; ``n_levels`` = never."""
        raise NotImplementedError

    def keep(self, counts: torch.Tensor) -> torch.Tensor:
        """(H, W) bool from the per-level counts of agreeing sources (n_levels, H, W)."""
        raise NotImplementedError

    def fewest_sources(self) -> tuple[str, int] | None:
        """The setting that fixes how many agreeing sources a pixel needs at least, and that number, so that an
        empty fusion of a handful of photos can name what to change; None where no one setting does."""
        return None

    def level_counts(self, levels: torch.Tensor) -> torch.Tensor:
        """(n_levels, H, W) number of sources agreeing at each level, from :meth:`agreement_level`'s (S, H, W)."""
        n_src, height, width = levels.shape
        first = torch.zeros(self.n_levels + 1, height * width, dtype=torch.int32, device=levels.device)
        first.scatter_add_(0, levels.reshape(n_src, -1), torch.ones(n_src, height * width, dtype=torch.int32,
                                                                     device=levels.device))
        return first[:-1].cumsum(0, dtype=torch.int32).reshape(self.n_levels, height, width)

    def settings(self) -> dict:
        """The method and every threshold, as recorded in the PLY sidecar."""
        return {"method": self.method, "confidence_threshold": self.confidence_threshold,
                "keep_reference_above": self.keep_reference_above, "confidence": self.confidence}

    def __repr__(self) -> str:
        args = ", ".join(f"{k}={v!r}" for k, v in self.settings().items() if k != "method")
        return f"{type(self).__name__}({args})"

    # ---- the loop

    def filter_reference(self, ref: FusionView, sources: Sequence[FusionView]) -> tuple[torch.Tensor, torch.Tensor]:
        """Fused depth (H, W) and the mask (H, W) of the pixels that survive, for one reference view."""
        depth_ref = ref.depth
        counts = depth_sum = None
        for start in range(0, len(sources), self.source_chunk):
            chunk = sources[start:start + self.source_chunk]
            rep = reproject(depth_ref, ref.intrinsic, ref.extrinsic,
                            torch.stack([v.depth for v in chunk]), torch.stack([v.intrinsic for v in chunk]),
                            torch.stack([v.extrinsic for v in chunk]))
            levels = self.agreement_level(rep, depth_ref)                             # (S, H, W)
            chunk_counts = self.level_counts(levels)
            chunk_sum = torch.where(levels < self.n_levels, rep.depth, torch.zeros_like(rep.depth)).sum(0)
            counts = chunk_counts if counts is None else counts + chunk_counts
            depth_sum = chunk_sum if depth_sum is None else depth_sum + chunk_sum
        if counts is None:  # no sources: nothing can be consistent
            return depth_ref, torch.zeros_like(depth_ref, dtype=torch.bool)
        fused = (depth_ref + depth_sum) / (counts[-1] + 1).to(depth_ref.dtype)
        if self.keep_reference_above is not None:
            fused = torch.where(ref.confidence > self.keep_reference_above, depth_ref, fused)
        mask = (ref.confidence > self.confidence_threshold) & self.keep(counts) & (depth_ref > 0)
        return fused, mask

    def fuse_views(self, views: Mapping[int, FusionView], pairs: Sequence[tuple[int, Sequence[int]]]
                   ) -> FusedCloud:
        """Fuse every (reference, [sources]) of ``pairs`` (e.g. pair.txt's, scores dropped) over ``views``."""
        points, colors, counts = [], [], {}
        progress = LoopProgress(len(pairs), "fusing views",
                                lambda done, total, s: f"fused {done}/{total} reference views ({s:.0f} s)", log,
                                shown=len(pairs) >= PROGRESS_FROM)
        for ref_id, src_ids in pairs:
            ref = views[ref_id]
            fused, mask = self.filter_reference(ref, [views[s] for s in src_ids if s in views])
            world = backproject(fused, ref.intrinsic, ref.extrinsic)[mask]
            points.append(world.float().cpu().numpy())
            colors.append(_colors(ref.image, tuple(fused.shape), mask))
            counts[int(ref_id)] = int(mask.sum())
            progress.advance()
        progress.close()
        if not points:
            return FusedCloud(np.zeros((0, 3), np.float32), np.zeros((0, 3), np.uint8), counts)
        return FusedCloud(np.concatenate(points), np.concatenate(colors), counts)
