"""The network: parameter counts of the paper, output contract, input checks, module semantics."""
import pytest
import torch
from helpers.network import make_inputs

from mvsmamba.models import MVSMambaNet
from mvsmamba.models.aggregation import FeatureAggregation, MambaAggregation, SDMModule
from mvsmamba.models.aggregation.mamba import DMModule


def count(module):
    return sum(p.numel() for p in module.parameters())


def full_net(**kwargs):
    return MVSMambaNet(aggregation=lambda **ch: MambaAggregation(**ch, **kwargs))


def test_parameter_counts_match_the_authors_release():
    assert count(full_net()) == 1_310_652          # paper: 1.31 M
    assert count(MVSMambaNet()) == 983_228         # w/o aggregation: 0.98 M
    net = full_net()
    assert count(net.feature.aggregation.dm["0"]) == 163_712
    assert count(net.feature.aggregation.sdm) == 163_712
    assert count(net.reg) == 777_636
    assert count(net.feature) == 533_016


def test_ablation_parameter_counts_follow_from_the_same_modules():
    assert round(count(full_net(mlp=False)) / 1e6, 2) == 1.24
    assert round(count(full_net(shared=True)) / 1e6, 2) == 1.21
    assert round(count(full_net(sdm_scales=())) / 1e6, 2) == 1.15
    assert round(count(full_net(dm_scales=())) / 1e6, 2) == 1.15


def test_forward_contract_shapes_and_ranges():
    net = full_net().eval()
    imgs, proj, depth_values = make_inputs(batch=2)
    with torch.no_grad():
        out = net(imgs, proj, depth_values)
    assert out["depth"].shape == (2, 64, 128)
    assert out["photometric_confidence"].shape == (2, 64, 128)
    for stage, (num, scale) in zip(("stage1", "stage2", "stage3", "stage4"), ((32, 8), (16, 4), (8, 2), (4, 1))):
        s = out[stage]
        assert s["hypo_depth"].shape == (2, num, 64 // scale, 128 // scale)
        assert s["attn_weight"].shape == s["hypo_depth"].shape
        torch.testing.assert_close(s["attn_weight"].sum(1), torch.ones(2, 64 // scale, 128 // scale))
    first = out["stage1"]["hypo_depth"]
    torch.testing.assert_close(first[:, 0], torch.full_like(first[:, 0], 935.0))
    torch.testing.assert_close(first[:, -1], torch.full_like(first[:, 0], 425.0))
    inverse = 1.0 / first[0, :, 0, 0]
    torch.testing.assert_close(inverse.diff(), torch.full((31,), float(inverse.diff()[0])), rtol=1e-4, atol=1e-9)
    # refinement may leave the initial range by a few intervals, never by much
    assert bool(((out["depth"] >= 350) & (out["depth"] <= 1100)).all())


def test_a_wide_range_is_left_by_the_authors_cascade_and_kept_with_clamp_to_range():
    imgs, proj, _ = make_inputs(batch=1, height=128, width=128)
    depth_values = torch.tensor([[100.0, 1400.0]])  # 14x: the widest the transfer scenes give
    ranges = {}
    for clamp in (False, True):
        torch.manual_seed(0)
        net = MVSMambaNet(aggregation=lambda **ch: MambaAggregation(**ch), clamp_to_range=clamp).eval()
        with torch.no_grad():
            out = net(imgs, proj, depth_values)
        ranges[clamp] = [(float(out[s]["hypo_depth"].min()), float(out[s]["hypo_depth"].max()))
                         for s in ("stage1", "stage2", "stage3", "stage4")]
    assert max(high for _, high in ranges[False]) > 3 * 1400  # a far estimate's next stage searches far beyond
    for low, high in ranges[True]:
        assert 100 * (1 - 1e-5) <= low and high <= 1400 * (1 + 1e-5)
    assert ranges[True][0] == ranges[False][0]  # stage 1 is the same


def test_backward_reaches_every_parameter():
    net = full_net().train()
    imgs, proj, depth_values = make_inputs()
    out = net(imgs, proj, depth_values)
    loss = sum(out[s]["attn_weight"].square().mean() for s in ("stage1", "stage2", "stage3", "stage4"))
    loss.backward()
    missing = [n for n, p in net.named_parameters() if p.grad is None]
    assert missing == []


@pytest.mark.parametrize("height,width", [(96, 128), (64, 100)])
def test_rejects_sizes_that_are_not_multiples_of_64(height, width):
    imgs, proj, depth_values = make_inputs(height=64, width=128)
    imgs = torch.rand(1, 3, 3, height, width)
    with pytest.raises(ValueError, match="multiple of 64"):
        MVSMambaNet()(imgs, proj, depth_values)


def test_rejects_a_single_view_and_bad_groups():
    imgs, proj, depth_values = make_inputs(views=1)
    with pytest.raises(ValueError, match="at least one source"):
        MVSMambaNet()(imgs, proj, depth_values)
    with pytest.raises(ValueError, match="do not divide"):
        MVSMambaNet(groups=(4, 4, 3, 4))


def test_dm_reference_is_refined_source_after_source():
    torch.manual_seed(0)
    agg = MambaAggregation((64, 32, 16, 8), 64, scan_backend="reference").eval()
    feats = [torch.randn(1, 3, c, 8 // 2 ** 0 * 2 ** s, 8 * 2 ** s) for s, c in enumerate((8, 4, 4, 4))]
    feats[0] = torch.randn(1, 3, 64, 4, 6)
    with torch.no_grad():
        out = agg.encoder(feats)[0]
        dm = agg.dm["0"]
        ref1, src1 = dm(feats[0][:, 0], feats[0][:, 1], 0)
        ref2, src2 = dm(ref1, feats[0][:, 2], 1)
    torch.testing.assert_close(out[:, 0], ref2)
    torch.testing.assert_close(out[:, 1], src1)
    torch.testing.assert_close(out[:, 2], src2)


def test_sdm_token_layouts_differ_only_in_how_tokens_are_formed():
    torch.manual_seed(0)
    paper = SDMModule(8, scan_backend="reference").eval()
    authors = SDMModule(8, token_layout="authors", scan_backend="reference").eval()
    authors.load_state_dict(paper.state_dict())
    x = torch.randn(2, 8, 6, 4)
    with torch.no_grad():
        assert paper(x).shape == x.shape == authors(x).shape
        assert not torch.allclose(paper(x), authors(x))
    # with blocks reduced to their residual (zero output projection) and no MLP, both layouts are exact round trips
    for layout in ("paper", "authors"):
        m = SDMModule(8, token_layout=layout, mlp=False, scan_backend="reference")
        for block in m.layers:
            torch.nn.init.zeros_(block.mixer.out_proj.weight)
        with torch.no_grad():
            torch.testing.assert_close(m(x), x, rtol=0, atol=0)
    odd = torch.randn(1, 8, 5, 7)
    with torch.no_grad():
        assert paper(odd).shape == odd.shape


def test_aggregation_none_is_identity_hooks():
    agg = FeatureAggregation()
    x = [torch.randn(1, 2, 4, 4, 4)]
    assert agg.encoder(x) is x or agg.encoder(x) == x
    assert count(agg) == 0


def test_dm_rejects_odd_sizes():
    dm = DMModule(8, scan_backend="reference")
    with pytest.raises(ValueError, match="even"):
        dm(torch.randn(1, 8, 5, 4), torch.randn(1, 8, 5, 4), 0)


@pytest.mark.parametrize("kwargs", [dict(sdm_scales=(4,)), dict(dm_scales=(-1,)), dict(dm_scales=(0, 0))])
def test_impossible_placements_list_the_valid_scales(kwargs):
    with pytest.raises(ValueError, match=r"scales must be distinct values of \[0, 1, 2, 3\]"):
        full_net(**kwargs)


def test_unknown_scan_lists_the_valid_ones():
    with pytest.raises(ValueError, match="vmamba"):
        full_net(scan="zigzag")
