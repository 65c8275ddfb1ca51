"""Inverse-depth hypotheses of the cascade: uniform in 1/depth over the range, then around the previous estimate."""
from __future__ import annotations

import torch
import torch.nn.functional as F


def initial_inverse_hypotheses(depth_values: torch.Tensor, num: int, height: int, width: int) -> torch.Tensor:
    """depth_values (B, D0) with range [first, last] (mm) -> hypotheses (B, num, H, W), far to near, uniform in 1/depth."""
    inv_far = 1.0 / depth_values[:, -1]
    inv_near = 1.0 / depth_values[:, 0]
    steps = torch.linspace(0.0, 1.0, num, device=depth_values.device, dtype=depth_values.dtype)
    inverse = inv_far[:, None] + (inv_near - inv_far)[:, None] * steps[None]
    return (1.0 / inverse)[:, :, None, None].expand(-1, -1, height, width).contiguous()


def inverse_range_around(depth: torch.Tensor, hypotheses: torch.Tensor, ratio: float) -> tuple[torch.Tensor, torch.Tensor]:
    """Next range in inverse depth: 1/depth +- ratio x the current inverse interval. Returns (inv_near, inv_far) (B, H, W)."""
    interval = 1.0 / hypotheses[:, 2] - 1.0 / hypotheses[:, 1]
    return 1.0 / depth + ratio * interval, 1.0 / depth - ratio * interval


def refined_inverse_hypotheses(inv_near: torch.Tensor, inv_far: torch.Tensor, num: int) -> torch.Tensor:
    """Uniform inverse hypotheses between inv_far and inv_near (B, h, w), upsampled x2 -> (B, num, 2h, 2w) depths."""
    steps = torch.linspace(0.0, 1.0, num, device=inv_near.device, dtype=inv_near.dtype)[None, :, None, None]
    inverse = inv_far[:, None] + (inv_near - inv_far)[:, None] * steps
    inverse = F.interpolate(inverse, scale_factor=2, mode="bilinear", align_corners=True)
    return 1.0 / inverse
