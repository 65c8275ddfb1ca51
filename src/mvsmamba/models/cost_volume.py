"""Plane-sweep warping, group-wise correlation and attention-weighted fusion of pairwise costs (MVSTER style)."""
from __future__ import annotations

import math

import torch
import torch.nn.functional as F

from mvsmamba.models import fast_paths


def projection(proj: torch.Tensor) -> torch.Tensor:
    """(B, 2, 4, 4) [extrinsic, intrinsic] -> (B, 4, 4) world-to-pixel projection K @ [R|t]."""
    out = proj[:, 0].clone()
    out[:, :3, :4] = proj[:, 1, :3, :3] @ proj[:, 0, :3, :4]
    return out


def _pixel_grid(height: int, width: int, device, dtype) -> torch.Tensor:
    """Homogeneous pixel coordinates (3, H*W), x then y."""
    y, x = torch.meshgrid(torch.arange(height, device=device, dtype=dtype),
                          torch.arange(width, device=device, dtype=dtype), indexing="ij")
    return torch.stack([x.reshape(-1), y.reshape(-1), torch.ones_like(x).reshape(-1)])


def warp(source: torch.Tensor, source_proj: torch.Tensor, reference_proj: torch.Tensor,
         depth: torch.Tensor, grid: torch.Tensor | None = None,
         reference_inverse: torch.Tensor | None = None) -> torch.Tensor:
    """Warp source features onto the reference view at each depth hypothesis.

    source (B, C, Hs, Ws); source_proj, reference_proj (B, 4, 4) projections; depth (B, D, H, W) mm;
    grid optional precomputed :func:`_pixel_grid` of the reference, reference_inverse optional precomputed
    inverse of reference_proj (both shared by all sources). Returns (B, C, D, H, W), zeros outside.
    """
    batch, channels, hs, ws = source.shape
    _, num, height, width = depth.shape
    with torch.no_grad():
        if reference_inverse is None:
            reference_inverse = torch.linalg.inv(reference_proj)
        transform = source_proj @ reference_inverse
        rotation, translation = transform[:, :3, :3], transform[:, :3, 3:4]
        if grid is None:
            grid = _pixel_grid(height, width, depth.device, depth.dtype)
        rays = rotation @ grid  # (B, 3, H*W)
        points = rays[:, :, None] * depth.reshape(batch, 1, num, -1) + translation[:, :, :, None]  # (B, 3, D, H*W)
        z = points[:, 2:3]
        z = torch.where(z == 0, torch.full_like(z, 1e-9), z)
        xy = points[:, :2] / z
        normalised = torch.stack([xy[:, 0] / ((ws - 1) / 2) - 1, xy[:, 1] / ((hs - 1) / 2) - 1], dim=-1)
    warped = F.grid_sample(source, normalised.view(batch, num * height, width, 2), mode="bilinear",
                           padding_mode="zeros", align_corners=True)
    return warped.view(batch, channels, num, height, width)


def group_correlation(reference: torch.Tensor, warped: torch.Tensor, groups: int) -> torch.Tensor:
    """reference (B, C, H, W), warped (B, C, D, H, W) -> mean inner product per channel group (B, G, D, H, W)."""
    batch, channels, num, height, width = warped.shape
    if channels % groups:
        raise ValueError(f"{groups} correlation groups do not divide {channels} feature channels")
    per_group = channels // groups
    ref = reference.view(batch, groups, per_group, 1, height, width)
    src = warped.view(batch, groups, per_group, num, height, width)
    if fast_paths.enabled() and not fast_paths.needs_grad(src, ref):
        return group_correlation_fast(ref, src)
    return group_correlation_plain(ref, src)


def group_correlation_plain(ref: torch.Tensor, src: torch.Tensor) -> torch.Tensor:
    """ref (B, G, C/G, 1, H, W), src (B, G, C/G, D, H, W) -> (B, G, D, H, W)."""
    return (src * ref).mean(2)


def group_correlation_fast(ref: torch.Tensor, src: torch.Tensor) -> torch.Tensor:
    """The same accumulated channel by channel: no (B, C, D, H, W) product. Inference only: under autograd the loop
    would cost a zero-filled full-size gradient per channel in the backward."""
    per_group = src.shape[2]
    cost = src[:, :, 0] * ref[:, :, 0]
    for k in range(1, per_group):
        cost = cost.addcmul_(src[:, :, k], ref[:, :, k])
    return cost.div_(per_group)


def fused_cost_volume(reference: torch.Tensor, sources: list[torch.Tensor], reference_proj: torch.Tensor,
                      source_projs: list[torch.Tensor], depth: torch.Tensor, groups: int,
                      temperature: float = 2.0) -> torch.Tensor:
    """Pairwise group correlations fused over sources with per-pixel, per-hypothesis attention weights.

    weight_k = softmax_D(sum_G cost_k / temperature) / sqrt(C); volume = sum_k weight_k cost_k / sum_k weight_k.
    Shapes: reference (B, C, H, W); sources[k] (B, C, H, W); *_proj (B, 4, 4); depth (B, D, H, W). -> (B, G, D, H, W).
    """
    channels, height, width = reference.shape[1:]
    # grid_sample returns the warped sources channels-first whatever their format; a channels-last reference
    # (the FPN's format on CPU) would make every per-channel read of the correlation strided: 3-6x slower
    reference = reference.contiguous()
    grid = _pixel_grid(height, width, depth.device, depth.dtype)
    with torch.no_grad():
        reference_inverse = torch.linalg.inv(reference_proj)
    weight_sum = 1e-8
    volume = 0
    for source, source_proj in zip(sources, source_projs):
        warped = warp(source, source_proj, reference_proj, depth, grid, reference_inverse)
        cost = group_correlation(reference, warped, groups)
        weight = torch.softmax(cost.sum(1) / temperature, dim=1) / math.sqrt(channels)
        weight_sum = weight_sum + weight
        volume = volume + weight.unsqueeze(1) * cost
    return volume / weight_sum.unsqueeze(1)
