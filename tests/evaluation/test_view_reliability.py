"""A view not to trust is named with its cause, from what the images show: texture, overlap, the depth range."""
import math

import torch

from mvsmamba.evaluation.view_reliability import judge, median_gradient, seen_by_sources, view_figures

H, W = 48, 64
K = torch.tensor([[50.0, 0, (W - 1) / 2], [0, 50.0, (H - 1) / 2], [0, 0, 1]])


def camera(x: float = 0.0, yaw_deg: float = 0.0) -> torch.Tensor:
    """World -> camera: at (x, 0, 0), turned about the y axis by ``yaw_deg``."""
    a = math.radians(yaw_deg)
    R = torch.tensor([[math.cos(a), 0, -math.sin(a)], [0, 1.0, 0], [math.sin(a), 0, math.cos(a)]])
    E = torch.eye(4)
    E[:3, :3], E[:3, 3] = R, -R @ torch.tensor([x, 0.0, 0.0])
    return E


def figures(image, depth, confidence, sources, depth_range=(5.0, 20.0)):
    return view_figures(image, depth, confidence, 0.5, depth_range, K, camera(), sources)


def test_a_textured_overlapping_view_inside_its_range_is_reliable_and_names_no_cause():
    image = torch.rand(H, W, 3, generator=torch.Generator().manual_seed(0))
    depth, confidence = torch.full((H, W), 10.0), torch.full((H, W), 0.8)
    f = figures(image, depth, confidence, [(K, camera(0.3), (H, W))])
    assert f["texture"] > 0.05 and f["overlap"] > 0.9 and f["at_range_ends"] == 0
    assert f["confident"] == 1 and f["plausible"] == 1
    verdict = judge(f)
    assert verdict.reliable and verdict.causes == []


def test_each_cause_is_named_in_the_line_of_an_unreliable_view():
    flat = torch.full((H, W, 3), 0.5)
    depth, confidence = torch.full((H, W), 19.99), torch.full((H, W), 0.1)  # at the range's far end
    f = figures(flat, depth, confidence, [(K, camera(0.0, 180.0), (H, W))])  # the source looks away
    verdict = judge(f)
    assert not verdict.reliable
    line = verdict.line("IMG_5")
    assert line.startswith("view IMG_5: unreliable: 0 % of its pixels are plausible; ")
    assert "little texture" in line and "sources see only 0 %" in line and "100 % of its depth lies at the ends" in line


def test_a_source_beside_the_reference_sees_the_share_its_frustum_covers():
    depth = torch.full((H, W), 10.0)
    # shifted by half the width seen at depth 10 (W / 50 * 10 = 12.8 units wide): it sees about half
    share = seen_by_sources(depth, K, camera(), [(K, camera(6.4), (H, W))])
    assert abs(share - 0.5) < 0.05
    assert seen_by_sources(torch.zeros(H, W), K, camera(), [(K, camera(), (H, W))]) == 0.0


def test_the_gradient_reads_channels_first_or_last():
    image = torch.rand(3, H, W, generator=torch.Generator().manual_seed(1))
    assert median_gradient(image) == median_gradient(image.permute(1, 2, 0))


def test_plausible_pixels_reach_half_the_fusion_threshold_and_a_cause_alone_makes_a_view_unreliable():
    image = torch.rand(H, W, 3, generator=torch.Generator().manual_seed(2))
    depth = torch.full((H, W), 10.0)
    confidence = torch.full((H, W), 0.3)  # below the threshold 0.5, above half of it
    f = figures(image, depth, confidence, [(K, camera(0.3), (H, W))])
    assert f["confident"] == 0 and f["plausible"] == 1
    assert judge(f).reliable
    just_below = figures(image, depth, torch.full((H, W), 0.249), [(K, camera(0.3), (H, W))])
    assert just_below["plausible"] == 0 and not judge(just_below).reliable
    flat = figures(torch.full((H, W, 3), 0.5), depth, confidence, [(K, camera(0.3), (H, W))])
    verdict = judge(flat)  # the confidence is fooled by a uniform image; the texture is not
    assert flat["plausible"] == 1 and not verdict.reliable and verdict.causes[0].startswith("little texture")
