"""ET aggregation: parameter count, line pairs from the cameras, network forward/backward, epipolar locality."""
import math

import pytest
import torch
from helpers.network import make_inputs

from mvsmamba.models import MVSMambaNet
from mvsmamba.models.aggregation.et import EpipolarAggregation, epipolar_line_pairs
from mvsmamba.models.cost_volume import projection


def count(module):
    return sum(p.numel() for p in module.parameters())




def pair(proj, view, **kwargs):
    p = proj["stage1"]
    return epipolar_line_pairs(projection(p[:, 0])[0], projection(p[:, view])[0], *kwargs.pop("size"), **kwargs)


def test_parameter_count_matches_the_paper():
    net = MVSMambaNet(aggregation=lambda **ch: EpipolarAggregation(**ch))
    assert count(net) == 1_090_940  # paper: 1.09 M
    assert count(net.feature.aggregation) == 107_712


def test_needs_cameras():
    with pytest.raises(ValueError, match="proj_matrices"):
        EpipolarAggregation().encoder([torch.zeros(1, 2, 64, 4, 4)], None)


def test_rectified_cameras_give_rows_or_columns():
    rows = torch.arange(8)[:, None].expand(8, 16).reshape(-1)
    cols = torch.arange(16)[None].expand(8, 16).reshape(-1)
    for view in (1, 2):
        r, s = pair(make_inputs()[1], view, size=(8, 16), intercept_step=1.0)
        assert torch.equal(r, rows) and torch.equal(s, rows)
        r, s = pair(make_inputs(axis=1)[1], view, size=(8, 16), intercept_step=1.0)
        assert torch.equal(r, cols) and torch.equal(s, cols)
    # ET-MVSNet's default intercept step of 10: reference rows 10j..10j+9 pair with the one source row 10j
    r, s = pair(make_inputs(height=256)[1], 1, size=(32, 16))
    band = torch.arange(32) // 10
    assert torch.equal(r.view(32, 16), band[:, None].expand(32, 16))
    src = torch.where(torch.arange(32) % 10 == 0, band, -1)
    assert torch.equal(s.view(32, 16), src[:, None].expand(32, 16))


def test_general_cameras_source_lines_are_epipolar_lines():
    """A reference pixel's line (intercept step 1) contains its depth-swept projections, up to the quantisation."""
    height, width = 24, 32
    K = torch.tensor([[40.0, 0, 16, 0], [0, 40.0, 12, 0], [0, 0, 1, 0], [0, 0, 0, 1]], dtype=torch.float64)
    c, s_ = math.cos(0.2), math.sin(0.2)
    E = torch.tensor([[c, 0, s_, 30.0], [0, 1, 0, 5.0], [-s_, 0, c, 4.0], [0, 0, 0, 1]], dtype=torch.float64)
    ref_ids, src_ids = epipolar_line_pairs(K, K @ E, height, width, slope_step=0.01, intercept_step=1.0)
    assert int(ref_ids.max()) > 5
    y, x = divmod(int((ref_ids >= 0).nonzero()[len(ref_ids) // 3]), width)
    line = (src_ids == ref_ids[y * width + x]).nonzero().squeeze(1)
    for depth in (50.0, 200.0, 1000.0):
        point = K @ E @ torch.linalg.inv(K) @ torch.tensor([x * depth, y * depth, depth, 1.0], dtype=torch.float64)
        u, v = point[0] / point[2], point[1] / point[2]
        if 0 <= u < width and 0 <= v < height:
            gap = torch.hypot(line % width - u, line // width - v).min()
            assert gap < 2.5


def test_network_forward_backward():
    net = MVSMambaNet(aggregation=lambda **ch: EpipolarAggregation(**ch)).train()
    imgs, proj, depth_values = make_inputs(height=256)  # 32 rows at 1/8: four ET lines
    out = net(imgs, proj, depth_values)
    assert out["depth"].shape == (1, 256, 128) and torch.isfinite(out["depth"]).all()
    loss = sum(out[s]["attn_weight"].square().mean() for s in ("stage1", "stage2", "stage3", "stage4"))
    loss.backward()
    assert [n for n, p in net.named_parameters() if p.grad is None] == []
    assert all(torch.isfinite(p.grad).all() for p in net.feature.aggregation.parameters())


def test_reference_unchanged_and_sources_see_only_their_line():
    torch.manual_seed(0)
    module = EpipolarAggregation(intercept_step=1.0).eval()
    proj = make_inputs()[1]
    feats = [torch.randn(1, 3, 64, 8, 16)] + [torch.randn(1, 3, c, 8 * 2 ** s, 16 * 2 ** s)
                                               for s, c in zip(range(1, 4), (32, 16, 8))]
    with torch.no_grad():
        out = module.encoder(feats, proj)
        assert torch.equal(out[0][:, 0], feats[0][:, 0])
        assert all(o is f for o, f in zip(out[1:], feats[1:]))
        assert not torch.allclose(out[0][:, 1:], feats[0][:, 1:])
        for row, other, same in ((3, 5, True), (3, 3, False), (0, 7, True), (6, 6, False)):
            moved = [f.clone() for f in feats]
            moved[0][0, 0, :, other, 11] += 5.0
            changed = module.encoder(moved, proj)[0][0, 1:, :, row]
            assert torch.allclose(changed, out[0][0, 1:, :, row]) == same, (row, other)
