"""The shared geometric check on a fronto-parallel plane seen by cameras translated along x (closed forms)."""
import math

import pytest
import torch

from mvsmamba.fusion import backproject, reproject

H, W, F, DEPTH = 48, 64, 80.0, 500.0
K = torch.tensor([[F, 0.0, 31.5], [0.0, F, 23.5], [0.0, 0.0, 1.0]], dtype=torch.float64)


def camera(x_mm: float) -> torch.Tensor:
    """World->camera of a camera at (x_mm, 0, 0) looking along +z."""
    E = torch.eye(4, dtype=torch.float64)
    E[0, 3] = -x_mm
    return E


def plane(depth=DEPTH, shape=(H, W)):
    return torch.full(shape, depth, dtype=torch.float64)


def test_exact_depths_have_zero_reprojection_error():
    rep = reproject(plane(), K, camera(0), torch.stack([plane(), plane()]), torch.stack([K, K]),
                    torch.stack([camera(20.0), camera(-30.0)]))
    inside = torch.isfinite(rep.dist)
    assert inside.float().mean() > 0.5  # most pixels land inside both sources
    assert rep.dist[inside].abs().max() < 1e-9
    assert rep.depth_diff[inside].max() < 1e-9
    assert torch.allclose(rep.depth[inside], torch.tensor(DEPTH, dtype=torch.float64))


@pytest.mark.parametrize("delta", [0.5, 2.0, -1.0])
def test_known_depth_offset_gives_the_closed_form_errors(delta):
    baseline = 20.0
    rep = reproject(plane(), K, camera(0), plane(DEPTH + delta)[None], K[None], camera(baseline)[None])
    inside = torch.isfinite(rep.dist)
    # the pixel moves by f b / Z into the source and back by f b / (Z + delta)
    expected = F * baseline * abs(delta) / (DEPTH * (DEPTH + delta))
    assert torch.allclose(rep.dist[inside], torch.tensor(expected, dtype=torch.float64), atol=1e-9)
    assert torch.allclose(rep.depth_diff[inside], torch.tensor(abs(delta), dtype=torch.float64), atol=1e-9)


def test_batched_sources_equal_one_by_one():
    depth_ref = plane() + torch.linspace(0, 30, W, dtype=torch.float64)  # a slanted plane
    sources = [(plane() + 3.0, camera(15.0)), (plane() - 2.0, camera(-25.0)), (plane(), camera(5.0))]
    batched = reproject(depth_ref, K, camera(0), torch.stack([d for d, _ in sources]), K.expand(3, 3, 3),
                        torch.stack([e for _, e in sources]))
    for s, (depth, E) in enumerate(sources):
        single = reproject(depth_ref, K, camera(0), depth[None], K[None], E[None])
        assert torch.equal(single.dist[0], batched.dist[s])
        assert torch.equal(single.depth_diff[0], batched.depth_diff[s])


def test_missing_depth_or_leaving_the_source_is_never_consistent():
    src = plane()
    src[:, : W // 2] = 0.0  # no depth on the left half of the source
    rep = reproject(plane(), K, camera(0), src[None], K[None], camera(0.0)[None])
    assert torch.isinf(rep.dist[0, :, : W // 2 - 1]).all()
    assert torch.isfinite(rep.dist[0, :, W // 2 + 1:]).all()
    ref = plane()
    ref[0, 0] = 0.0
    rep = reproject(ref, K, camera(0), plane()[None], K[None], camera(0.0)[None])
    assert math.isinf(rep.dist[0, 0, 0]) and math.isinf(rep.depth_diff[0, 0, 0])


def test_backproject_inverts_the_projection():
    E = camera(12.0)
    world = backproject(plane(), K, E)
    cam = world.reshape(-1, 3) @ E[:3, :3].T + E[:3, 3]
    pix = cam @ K.T
    assert torch.allclose(cam[:, 2], torch.tensor(DEPTH, dtype=torch.float64))
    assert torch.allclose(pix[:, 0] / pix[:, 2], torch.arange(W, dtype=torch.float64).repeat(H))


@pytest.mark.gpu
def test_runs_on_cuda():
    if not torch.cuda.is_available():
        pytest.skip("no CUDA device")
    cuda = [t.cuda() for t in (plane(), K, camera(0), plane()[None], K[None], camera(10.0)[None])]
    rep = reproject(*cuda)
    assert rep.dist.is_cuda and rep.dist[torch.isfinite(rep.dist)].max() < 1e-6


def test_a_long_fusion_logs_its_progress_at_every_tenth_without_a_terminal(caplog):
    import logging

    from mvsmamba.fusion.consistency import FusionView
    from mvsmamba.fusion.standard import StandardFusion

    K = torch.tensor([[80.0, 0, 15.5], [0, 80.0, 11.5], [0, 0, 1]], dtype=torch.float64)
    views = {v: FusionView(torch.full((24, 32), 500.0, dtype=torch.float64), torch.ones(24, 32, dtype=torch.float64),
                           K, torch.eye(4, dtype=torch.float64)) for v in range(20)}
    pairs = [(v, [(v + 1) % 20]) for v in range(20)]
    with caplog.at_level(logging.INFO, logger="mvsmamba.fusion.consistency"):  # under pytest stdout is no terminal
        cloud = StandardFusion(min_sources=1).fuse_views(views, pairs)
    lines = [r.getMessage() for r in caplog.records if r.getMessage().startswith("fused ")]
    assert [line.split(" (")[0] for line in lines] == [f"fused {2 * k}/20 reference views" for k in range(1, 11)]
    assert len(cloud.points) == 20 * 24 * 32
    caplog.clear()
    with caplog.at_level(logging.INFO, logger="mvsmamba.fusion.consistency"):
        StandardFusion(min_sources=1).fuse_views(views, pairs[:5])  # a short fusion: no progress lines
    assert not [r for r in caplog.records if r.getMessage().startswith("fused ")]
