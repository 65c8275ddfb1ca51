"""Plane-sweep warping and group correlation against plain float64 / unfused formulas."""
from __future__ import annotations

import math

import pytest
import torch
from helpers.warping import warp_source  # the independent float64 warp

from mvsmamba.models.cost_volume import (
    fused_cost_volume,
    group_correlation,
    projection,
    warp,
)


def cameras(height=48, width=64):
    """(2, 4, 4) [extrinsic, intrinsic] of a reference at the origin and a source 40 mm to the side, turned 3 deg."""
    intrinsic = torch.eye(4)
    intrinsic[:3, :3] = torch.tensor([[60.0, 0, width / 2], [0, 60.0, height / 2], [0, 0, 1]])
    angle = math.radians(3.0)
    source = torch.eye(4)
    source[:3, :3] = torch.tensor([[math.cos(angle), 0, math.sin(angle)], [0, 1, 0],
                                   [-math.sin(angle), 0, math.cos(angle)]])
    source[:3, 3] = torch.tensor([-40.0, 5.0, 2.0])
    return torch.stack([torch.eye(4), intrinsic]), torch.stack([source, intrinsic])


def test_warp_matches_an_independent_float64_warp_at_every_hypothesis():
    height, width = 48, 64
    reference_cam, source_cam = cameras(height, width)
    image = torch.rand(3, height, width, generator=torch.Generator().manual_seed(0))
    depths = torch.tensor([400.0, 550.0, 700.0])
    plane = depths[None, :, None, None].expand(1, 3, height, width).contiguous()
    warped = warp(image[None], projection(source_cam[None]), projection(reference_cam[None]), plane)
    assert warped.shape == (1, 3, 3, height, width)
    for k, depth in enumerate(depths):
        expected, inside = warp_source(image, reference_cam, source_cam, torch.full((height, width), float(depth)))
        assert inside.float().mean() > 0.5
        error = (warped[0, :, k] - expected).abs()[:, inside].max().item()
        assert error < 1e-3, f"hypothesis {k}: {error:.2e}"


def test_shared_reference_inverse_gives_the_same_warp():
    reference_cam, source_cam = cameras()
    features = torch.randn(2, 8, 48, 64)
    depth = torch.linspace(400, 700, 4)[None, :, None, None].expand(2, 4, 48, 64).contiguous()
    reference_proj = projection(reference_cam[None].expand(2, 2, 4, 4))
    source_proj = projection(source_cam[None].expand(2, 2, 4, 4))
    plain = warp(features, source_proj, reference_proj, depth)
    shared = warp(features, source_proj, reference_proj, depth, reference_inverse=torch.linalg.inv(reference_proj))
    torch.testing.assert_close(shared, plain, rtol=0, atol=0)


@pytest.mark.parametrize("channels, groups", [(8, 4), (64, 8), (16, 16), (12, 1)])
def test_group_correlation_is_the_mean_inner_product_per_group(channels, groups):
    gen = torch.Generator().manual_seed(channels)
    reference = torch.randn(2, channels, 6, 5, generator=gen, requires_grad=True)
    warped = torch.randn(2, channels, 3, 6, 5, generator=gen, requires_grad=True)
    cost = group_correlation(reference, warped, groups)
    per = channels // groups
    expected = (warped.view(2, groups, per, 3, 6, 5) * reference.view(2, groups, per, 1, 6, 5)).mean(2)
    torch.testing.assert_close(cost, expected, rtol=1e-6, atol=1e-6)
    with torch.no_grad():  # the accumulating loop that inference takes
        torch.testing.assert_close(group_correlation(reference, warped, groups), expected, rtol=1e-6, atol=1e-6)
    weights = torch.randn(cost.shape, generator=gen)
    grads = torch.autograd.grad((cost * weights).sum(), [reference, warped])
    expected_grads = torch.autograd.grad((expected * weights).sum(), [reference, warped])
    for grad, expected_grad in zip(grads, expected_grads):
        torch.testing.assert_close(grad, expected_grad, rtol=1e-6, atol=1e-6)


def test_group_correlation_rejects_groups_that_do_not_divide_the_channels():
    with pytest.raises(ValueError, match="3 correlation groups do not divide 8"):
        group_correlation(torch.zeros(1, 8, 2, 2), torch.zeros(1, 8, 1, 2, 2), 3)


def test_fused_volume_of_one_source_is_its_correlation():
    reference_cam, source_cam = cameras()
    gen = torch.Generator().manual_seed(2)
    reference, source = torch.randn(1, 8, 48, 64, generator=gen), torch.randn(1, 8, 48, 64, generator=gen)
    depth = torch.linspace(400, 700, 4)[None, :, None, None].expand(1, 4, 48, 64).contiguous()
    reference_proj, source_proj = projection(reference_cam[None]), projection(source_cam[None])
    volume = fused_cost_volume(reference, [source], reference_proj, [source_proj], depth, groups=4)
    expected = group_correlation(reference, warp(source, source_proj, reference_proj, depth), 4)
    torch.testing.assert_close(volume, expected, rtol=1e-5, atol=1e-6)
