"""Inputs of the network for its tests: random images seen by rectified cameras."""
from __future__ import annotations

import torch


def make_inputs(batch=1, views=3, height=64, width=128, axis=0):
    """Random images seen by rectified cameras translated by 20 mm per view along x (axis=0) or y (axis=1)."""
    torch.manual_seed(0)
    imgs = torch.rand(batch, views, 3, height, width)
    K = torch.tensor([[1.2 * width, 0, width / 2], [0, 1.2 * width, height / 2], [0, 0, 1.0]])
    proj = {}
    for stage, scale in zip(("stage1", "stage2", "stage3", "stage4"), (0.125, 0.25, 0.5, 1.0)):
        m = torch.zeros(batch, views, 2, 4, 4)
        for v in range(views):
            m[:, v, 0] = torch.eye(4)
            m[:, v, 0, axis, 3] = -20.0 * v
        m[:, :, 1, :3, :3] = K
        m[:, :, 1, :2] *= scale
        m[:, :, 1, 3, 3] = 1
        proj[stage] = m
    depth_values = torch.tensor([[425.0, 935.0]]).repeat(batch, 1)
    return imgs, proj, depth_values
