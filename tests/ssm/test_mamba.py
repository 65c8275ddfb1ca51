"""Mamba mixer, RMSNorm, MambaBlock and the prenorm-residual initialisation."""
from __future__ import annotations

import copy
import math

import pytest
import torch
from torch import nn

from mvsmamba.ssm import Mamba, MambaBlock, RMSNorm, rescale_prenorm_residual_

# parameter names and shapes of mamba_ssm.modules.mamba_simple.Mamba(64), in state_dict order
MAMBA_SIMPLE_64 = {
    "A_log": (128, 16),
    "D": (128,),
    "in_proj.weight": (256, 64),
    "conv1d.weight": (128, 1, 4),
    "conv1d.bias": (128,),
    "x_proj.weight": (36, 128),
    "dt_proj.weight": (128, 4),
    "dt_proj.bias": (128,),
    "out_proj.weight": (64, 128),
}


def count(module: nn.Module) -> int:
    return sum(p.numel() for p in module.parameters())


def test_parameter_counts():
    assert count(Mamba(64)) == 32_640
    assert count(MambaBlock(64)) == 32_704
    assert count(MambaBlock(64, norm="layer")) == 32_768


def test_state_dict_matches_mamba_simple_names_and_shapes():
    state = Mamba(64).state_dict()
    assert set(state) == set(MAMBA_SIMPLE_64)
    assert {k: tuple(v.shape) for k, v in state.items()} == MAMBA_SIMPLE_64
    # a checkpoint written with those names loads strictly
    foreign = {k: torch.randn(shape) for k, shape in MAMBA_SIMPLE_64.items()}
    model = Mamba(64)
    model.load_state_dict(foreign, strict=True)
    torch.testing.assert_close(model.x_proj.weight, foreign["x_proj.weight"])


def test_block_state_dict_keys():
    keys = set(MambaBlock(64).state_dict())
    assert keys == {"norm.weight"} | {f"mixer.{k}" for k in MAMBA_SIMPLE_64}
    assert {"norm.weight", "norm.bias"} <= set(MambaBlock(64, norm="layer").state_dict())


def test_shapes_follow_the_options():
    model = Mamba(48, d_state=8, d_conv=3, expand=3, dt_rank=5, bias=True, conv_bias=False)
    shapes = {k: tuple(v.shape) for k, v in model.state_dict().items()}
    assert shapes == {
        "A_log": (144, 8), "D": (144,), "in_proj.weight": (288, 48), "in_proj.bias": (288,),
        "conv1d.weight": (144, 1, 3), "x_proj.weight": (5 + 16, 144), "dt_proj.weight": (144, 5),
        "dt_proj.bias": (144,), "out_proj.weight": (48, 144), "out_proj.bias": (48,),
    }
    assert Mamba(65).dt_rank == 5  # ceil(65 / 16)


def test_initialisation():
    torch.manual_seed(0)
    model = Mamba(64, dt_min=0.002, dt_max=0.05)
    dt = nn.functional.softplus(model.dt_proj.bias.detach())
    assert dt.min() >= 0.002 * (1 - 1e-5) and dt.max() <= 0.05 * (1 + 1e-5)
    # log-uniform, so roughly half the channels lie below the geometric mean of the range
    below = (dt < math.sqrt(0.002 * 0.05)).float().mean()
    assert 0.3 < below < 0.7
    bound = model.dt_rank ** -0.5
    assert model.dt_proj.weight.abs().max() <= bound
    torch.testing.assert_close(-torch.exp(model.A_log), -torch.arange(1.0, 17.0).expand(128, 16))
    assert torch.equal(model.D.detach(), torch.ones(128))
    assert model.dt_proj.bias._no_reinit
    assert model.A_log._no_weight_decay and model.D._no_weight_decay
    constant = Mamba(64, dt_init="constant", dt_scale=2.0)
    assert torch.all(constant.dt_proj.weight == 2.0 * bound)


def test_dt_floor_applies_below_it():
    model = Mamba(16, dt_min=1e-6, dt_max=2e-6, dt_init_floor=1e-3)
    torch.testing.assert_close(nn.functional.softplus(model.dt_proj.bias.detach()), torch.full((32,), 1e-3))


def test_forward_shape_and_gradients_reach_every_parameter():
    torch.manual_seed(0)
    model = Mamba(32, d_state=8)
    x = torch.randn(3, 19, 32, requires_grad=True)
    y = model(x)
    assert y.shape == (3, 19, 32) and y.dtype == torch.float32
    y.square().mean().backward()
    for name, parameter in [("input", x), *model.named_parameters()]:
        assert parameter.grad is not None and parameter.grad.abs().sum() > 0, name


def test_causal():
    torch.manual_seed(0)
    model = MambaBlock(16, d_state=4)
    x = torch.randn(2, 40, 16)
    changed = x.clone()
    changed[:, 25] += 3.0
    with torch.no_grad():
        before, after = model(x), model(changed)
    torch.testing.assert_close(after[:, :25], before[:, :25], rtol=0, atol=1e-6)
    assert (after[:, 25:] - before[:, 25:]).abs().amax(dim=(0, 2)).min() > 1e-6  # and it does reach later steps


@pytest.mark.parametrize("backend", ["chunked", "cpu"])
def test_reference_and_fast_backends_agree(backend):
    torch.manual_seed(0)
    chunked = Mamba(32, scan_backend=backend)
    reference = copy.deepcopy(chunked)
    reference.scan_backend = "reference"
    x = torch.randn(2, 150, 32)
    outputs, grads = [], []
    for model in (reference, chunked):
        y = model(x)
        y.pow(2).sum().backward()
        outputs.append(y.detach())
        grads.append({k: p.grad for k, p in model.named_parameters()})
    torch.testing.assert_close(outputs[1], outputs[0], rtol=1e-5, atol=1e-6)
    for name in grads[0]:
        torch.testing.assert_close(grads[1][name], grads[0][name], rtol=1e-4, atol=1e-5, msg=name)


def test_float64_module():
    torch.manual_seed(0)
    model = Mamba(16, d_state=4).double()
    x = torch.randn(1, 12, 16, dtype=torch.float64)
    assert model(x).dtype == torch.float64


def test_unknown_options_raise():
    with pytest.raises(ValueError, match="scan_backend"):
        Mamba(16, scan_backend="fast")
    with pytest.raises(ValueError, match="dt_init"):
        Mamba(16, dt_init="normal")
    with pytest.raises(ValueError, match="norm"):
        MambaBlock(16, norm="batch")


def test_rmsnorm():
    norm = RMSNorm(6, eps=1e-5)
    assert [name for name, _ in norm.named_parameters()] == ["weight"]
    with torch.no_grad():
        norm.weight.copy_(torch.arange(1.0, 7.0))
    x = torch.tensor([[1.0, -2.0, 3.0, 0.0, 2.0, -1.0]])
    expected = x / math.sqrt((1 + 4 + 9 + 0 + 4 + 1) / 6 + 1e-5) * torch.arange(1.0, 7.0)
    torch.testing.assert_close(norm(x), expected)
    half = norm(x.to(torch.bfloat16))
    assert half.dtype == torch.bfloat16
    torch.testing.assert_close(half.float(), expected, rtol=1e-2, atol=1e-2)


def test_block_is_prenorm_residual():
    torch.manual_seed(0)
    block = MambaBlock(16, d_state=4)
    x = torch.randn(2, 9, 16)
    torch.testing.assert_close(block(x), x + block.mixer(block.norm(x)))
    layer = MambaBlock(16, norm="layer")
    assert isinstance(layer.norm, nn.LayerNorm) and isinstance(layer.mixer, Mamba)


def test_rescale_prenorm_residual():
    torch.manual_seed(0)
    layers = nn.ModuleList(MambaBlock(64, bias=True) for _ in range(4))
    before = copy.deepcopy(layers.state_dict())
    assert rescale_prenorm_residual_(layers, n_layer=4) is layers
    after = layers.state_dict()
    # kaiming_uniform_(a=sqrt(5)) draws from U(-1/sqrt(fan_in), 1/sqrt(fan_in)); then / sqrt(n_layer)
    bound = 1 / math.sqrt(128) / math.sqrt(4)
    for i in range(4):
        prefix = f"{i}.mixer."
        out_w = after[prefix + "out_proj.weight"]
        assert not torch.equal(out_w, before[prefix + "out_proj.weight"])
        assert out_w.abs().max() <= bound and out_w.abs().max() > 0.95 * bound
        assert torch.equal(after[prefix + "in_proj.bias"], torch.zeros(256))
        assert torch.equal(after[prefix + "out_proj.bias"], torch.zeros(64))
        # dt_proj.bias is marked _no_reinit; other weights are left as they were
        for name in ("dt_proj.bias", "dt_proj.weight", "in_proj.weight", "x_proj.weight", "A_log", "D"):
            assert torch.equal(after[prefix + name], before[prefix + name]), name
        assert torch.equal(after[f"{i}.norm.weight"], before[f"{i}.norm.weight"])
    with pytest.raises(ValueError):
        rescale_prenorm_residual_(layers, n_layer=0)


@pytest.mark.parametrize("backend", ["chunked", "cpu"])
@pytest.mark.parametrize("shared", [False, True])
def test_parallel_blocks_equal_running_each_block_on_its_sequence(shared, backend):
    from mvsmamba.ssm import MambaBlock, parallel_blocks

    torch.manual_seed(0)
    unique = [MambaBlock(16, scan_backend=backend) for _ in range(1 if shared else 4)]
    blocks = [unique[k % len(unique)] for k in range(4)]
    for block in unique:  # non-trivial norm weights and biases
        with torch.no_grad():
            block.norm.weight.uniform_(0.5, 1.5)
    x = torch.randn(2, 4, 37, 16, requires_grad=True)
    fused = parallel_blocks(blocks, x)
    looped = torch.stack([blocks[k](x[:, k]) for k in range(4)], dim=1)
    torch.testing.assert_close(fused, looped, rtol=1e-5, atol=1e-5)
    grads_fused = torch.autograd.grad(fused.square().sum(), [x, *unique[0].parameters()])
    grads_looped = torch.autograd.grad(looped.square().sum(), [x, *unique[0].parameters()])
    for a, b in zip(grads_fused, grads_looped):
        torch.testing.assert_close(a, b, rtol=1e-4, atol=1e-4)
