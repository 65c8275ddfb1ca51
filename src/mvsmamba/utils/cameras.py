"""Camera geometry shared by rooms that may not import each other (the network's confidence head, the view checks)."""
from __future__ import annotations

from typing import Sequence

import torch


def sources_seeing(depth: torch.Tensor, intrinsic: torch.Tensor, extrinsic: torch.Tensor,
                   sources: Sequence[tuple[torch.Tensor, torch.Tensor, tuple[int, int]]]) -> torch.Tensor:
    """(H, W) float64: how many of ``sources`` each reference pixel, placed at its depth, falls inside (pixel
    centres, half a pixel of border) and in front of. ``depth`` (H, W), ``intrinsic`` (3, 3), ``extrinsic`` world ->
    camera (4, 4), ``sources`` [(K (3, 3), E (4, 4), (H_s, W_s))]."""
    height, width = depth.shape
    ys, xs = torch.meshgrid(torch.arange(height, dtype=torch.float64, device=depth.device),
                            torch.arange(width, dtype=torch.float64, device=depth.device), indexing="ij")
    pixels = torch.stack([xs.reshape(-1), ys.reshape(-1), torch.ones(height * width, dtype=torch.float64,
                                                                      device=depth.device)])
    camera = torch.linalg.solve(intrinsic.double(), pixels) * depth.double().reshape(1, -1)
    world = torch.linalg.solve(extrinsic.double(), torch.cat([camera, torch.ones_like(camera[:1])]))
    count = torch.zeros(height * width, dtype=torch.float64, device=depth.device)
    for K, E, (source_height, source_width) in sources:
        points = (E.double() @ world)[:3]
        z = points[2]
        xy = (K.double() @ points)[:2] / z.clamp(min=1e-12)
        count += ((z > 0) & (xy[0] >= -0.5) & (xy[0] <= source_width - 0.5) & (xy[1] >= -0.5)
                  & (xy[1] <= source_height - 0.5)).double()
    return count.reshape(height, width)
