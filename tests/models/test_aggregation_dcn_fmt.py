"""TransMVSNet's DCN heads and FMT as aggregation variants: parameter counts, contract, module semantics."""
from pathlib import Path

import pytest
import torch
import torch.nn.functional as F
from helpers.network import make_inputs
from hydra.utils import instantiate
from omegaconf import OmegaConf
from torch import nn

from mvsmamba.models import MVSMambaNet
from mvsmamba.models.aggregation.dcn import DeformableAggregation, ModulatedDeformConv
from mvsmamba.models.aggregation.fmt import (
    FMTAggregation,
    linear_attention,
    sine_position_encoding,
)

STAGES = ("stage1", "stage2", "stage3", "stage4")
CONF = Path(__file__).resolve().parents[2] / "conf" / "aggregation"


def count(module):
    return sum(p.numel() for p in module.parameters())


def net_with(cls, **kwargs):
    return MVSMambaNet(aggregation=lambda **ch: cls(**ch, **kwargs))


def test_fmt_parameter_counts():
    net = net_with(FMTAggregation)
    assert count(net) == 1_265_788                       # paper: 1.27 M
    assert count(net.feature.aggregation) == 282_560
    assert count(net.feature.aggregation.fmt.layers[0]) == 33_472


def test_dcn_parameter_counts():
    net = net_with(DeformableAggregation)
    assert count(net.feature.aggregation) == 700_604     # four heads, 64 -> 64/32/16/8 channels
    assert count(net) == 1_647_480                       # paper: 1.65 M, heads in place of the FPN's output convs
    # the FPN drops its own output convolutions (36,352 parameters) when the heads replace them
    assert all(isinstance(getattr(net.feature, f"out{i}"), nn.Identity) for i in range(1, 5))


def test_dcn_transmvsnet_coarsest_head_option():
    assert count(net_with(DeformableAggregation, first_kernels=(1, 3, 3, 3))) == 1_614_712


@pytest.mark.parametrize("name,cls,total", [("dcn", DeformableAggregation, 1_647_480), ("fmt", FMTAggregation, 1_265_788)])
def test_configs_build_the_variants(name, cls, total):
    net = MVSMambaNet(aggregation=instantiate(OmegaConf.load(CONF / f"{name}.yaml")))
    assert type(net.feature.aggregation) is cls
    assert count(net) == total


@pytest.mark.parametrize("cls", [DeformableAggregation, FMTAggregation])
def test_full_network_forward_backward(cls):
    torch.manual_seed(0)
    net = net_with(cls).train()
    imgs, proj, depth_values = make_inputs(height=64, width=64)
    features = net.feature(imgs, proj)
    for stage, (c, scale) in zip(STAGES, ((64, 8), (32, 4), (16, 2), (8, 1))):
        assert features[stage].shape == (1, 3, c, 64 // scale, 64 // scale)
    out = net(imgs, proj, depth_values)
    assert out["depth"].shape == (1, 64, 64)
    assert out["photometric_confidence"].shape == (1, 64, 64)
    for stage, num in zip(STAGES, (32, 16, 8, 4)):
        assert out[stage]["hypo_depth"].shape[:2] == (1, num)
    loss = sum(out[s]["attn_weight"].square().mean() for s in STAGES)
    loss.backward()
    assert [n for n, p in net.named_parameters() if p.grad is None] == []


def random_outputs(batch=2, views=3, h=4, w=6):
    return {s: torch.randn(batch * views, c, h * 2 ** k, w * 2 ** k)
            for k, (s, c) in enumerate(zip(STAGES, (64, 32, 16, 8)))}


def test_fmt_reference_ignores_sources_and_sources_see_the_reference():
    torch.manual_seed(0)
    agg = FMTAggregation((64, 32, 16, 8), 64).eval()
    views = 3
    base = random_outputs(views=views)
    with torch.no_grad():
        out = agg.outputs(dict(base), views)
        moved_src = {s: x.clone() for s, x in base.items()}
        moved_src["stage1"].unflatten(0, (-1, views))[:, 1] += 1.0
        out_src = agg.outputs(moved_src, views)
        moved_ref = {s: x.clone() for s, x in base.items()}
        moved_ref["stage1"].unflatten(0, (-1, views))[:, 0] += 1.0
        out_ref = agg.outputs(moved_ref, views)
    for s in STAGES:
        a, b, r = (o[s].unflatten(0, (-1, views)) for o in (out, out_src, out_ref))
        assert a.shape == base[s].unflatten(0, (-1, views)).shape
        torch.testing.assert_close(b[:, 0], a[:, 0], rtol=0, atol=0)    # reference: only the self layers
        torch.testing.assert_close(b[:, 2], a[:, 2], rtol=0, atol=0)    # sources do not see each other
        assert not torch.allclose(b[:, 1], a[:, 1])
        assert not torch.allclose(r[:, 1], a[:, 1]) and not torch.allclose(r[:, 2], a[:, 2])


def test_linear_attention_equals_the_quadratic_formula():
    torch.manual_seed(0)
    q, k, v = torch.randn(2, 5, 3, 4), torch.randn(2, 7, 3, 4), torch.randn(2, 7, 3, 6)
    phi_q, phi_k = F.elu(q) + 1, F.elu(k) + 1
    scores = torch.einsum("nlhd,nshd->nhls", phi_q, phi_k)              # (N, H, L, S), all positive
    expected = torch.einsum("nhls,nshm->nlhm", scores, v) / (scores.sum(-1).transpose(1, 2)[..., None] + 1e-6)
    torch.testing.assert_close(linear_attention(q, k, v), expected)


def test_sine_position_encoding_layout():
    pe = sine_position_encoding(8, 3, 5)
    assert pe.shape == (1, 8, 3, 5)
    x = torch.arange(1, 6.0)
    torch.testing.assert_close(pe[0, 0, 1], torch.sin(x))                  # first frequency is 1
    torch.testing.assert_close(pe[0, 3, :, 2], torch.cos(torch.arange(1, 4.0)))


def test_dcn_with_zero_offsets_and_unit_masks_is_a_convolution():
    torch.manual_seed(0)
    dcn = ModulatedDeformConv(5, 7)
    nn.init.normal_(dcn.bias)
    x = torch.randn(2, 5, 6, 9)
    offset, mask = torch.zeros(2, 18, 6, 9), torch.ones(2, 9, 6, 9)
    torch.testing.assert_close(dcn.deform(x, offset, mask), F.conv2d(x, dcn.weight, dcn.bias, padding=1))
    # at initialisation the offset branch is zero: no offsets, masks sigmoid(0) = 1/2
    torch.testing.assert_close(dcn(x), 0.5 * F.conv2d(x, dcn.weight, padding=1) + dcn.bias[:, None, None])


def test_dcn_heads_replace_the_output_convs():
    torch.manual_seed(0)
    agg = DeformableAggregation((64, 32, 16, 8), 64).eval()
    decoder = [torch.randn(4, 64, 2 * 2 ** s, 3 * 2 ** s) for s in range(4)]
    with torch.no_grad():
        for s, f in enumerate(decoder):
            assert agg.decoder(s, f) is f
        out = agg.outputs(random_outputs(batch=2, views=2, h=2, w=3), 2)
        for s, (stage, c) in enumerate(zip(STAGES, (64, 32, 16, 8))):
            assert out[stage].shape == (4, c, 2 * 2 ** s, 3 * 2 ** s)
            torch.testing.assert_close(out[stage], agg.heads[s](decoder[s]))
    with pytest.raises(RuntimeError, match="decoder hook"):
        agg.outputs(random_outputs(), 3)
