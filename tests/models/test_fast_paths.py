"""Every CPU fast path of models/ (the policy: mvsmamba.models.fast_paths) computes what the plain implementation
beside it computes: outputs and gradients, path by path, and the whole network with every fast path switched off."""
from __future__ import annotations

import copy
import functools

import pytest
import torch

import mvsmamba.models.regularizer as regularizer
from mvsmamba.models import MVSMambaNet, fast_paths
from mvsmamba.models.aggregation import MambaAggregation
from mvsmamba.models.aggregation.mamba import DMModule
from mvsmamba.models.cost_volume import group_correlation_fast, group_correlation_plain
from mvsmamba.models.regularizer import CostRegularizer

# ----------------------------------------------------------------------------------------------- the regularizer

def run(module, volume, monkeypatch, slices: bool):
    """Logits, the gradients of a fixed projection of them (input and every parameter) and the BN buffers after
    one training forward, through the slices or through PyTorch's own 3-D modules."""
    module = copy.deepcopy(module).train()
    x = volume.clone().requires_grad_()
    logits = module.forward_fast(x) if slices else module.forward_plain(x)
    weights = torch.randn(logits.shape, generator=torch.Generator().manual_seed(1))
    (logits * weights).sum().backward()
    grads = {"input": x.grad, **{name: p.grad for name, p in module.named_parameters()}}
    return logits.detach(), grads, {name: b.clone() for name, b in module.named_buffers()}


@pytest.mark.parametrize("batch, groups, depth, height, width", [(1, 8, 8, 32, 40), (2, 4, 4, 16, 24), (1, 4, 1, 16, 16)])
def test_slices_path_equals_the_plain_modules(batch, groups, depth, height, width, monkeypatch):
    torch.manual_seed(0)
    module = CostRegularizer(groups, 8)
    volume = torch.randn(batch, groups, depth, height, width)
    fast, fast_grads, fast_buffers = run(module, volume, monkeypatch, slices=True)
    plain, plain_grads, plain_buffers = run(module, volume, monkeypatch, slices=False)
    assert fast.shape == (batch, depth, height, width)
    torch.testing.assert_close(fast, plain, rtol=1e-5, atol=1e-5)
    for name, grad in plain_grads.items():
        # sums over every voxel, summed in another order: the error is relative to the gradient's scale
        error = (fast_grads[name] - grad).abs().max().item()
        assert error <= 1e-5 * grad.abs().max().item(), f"{name}: {error:.2e}"
    for name, buffer in plain_buffers.items():
        torch.testing.assert_close(fast_buffers[name], buffer, msg=name)


def test_slices_path_is_taken_for_batch_1_cpu_float32_only(monkeypatch):
    volume = torch.zeros(1, 4, 2, 8, 8)
    weight = torch.zeros(1)
    assert regularizer._slices_apply(volume, weight) is torch.backends.mkldnn.is_available()
    assert not regularizer._slices_apply(volume.double(), weight.double())
    assert not regularizer._slices_apply(torch.zeros(2, 4, 2, 8, 8), weight)  # PyTorch's own oneDNN path is faster
    with torch.autocast("cpu", dtype=torch.bfloat16):
        assert not regularizer._slices_apply(volume, weight)


def test_bfloat16_autocast_still_runs_the_regularizer():
    module = CostRegularizer(4, 8).eval()
    with torch.inference_mode(), torch.autocast("cpu", dtype=torch.bfloat16):
        logits = module(torch.randn(1, 4, 2, 16, 16))
    assert logits.shape == (1, 2, 16, 16) and torch.isfinite(logits.float()).all()


# ----------------------------------------------------------------------------------------------- the others

@pytest.mark.parametrize("per_group", [1, 4])
def test_correlation_accumulated_per_channel_equals_the_mean_of_the_product(per_group):
    gen = torch.Generator().manual_seed(0)
    ref = torch.randn(2, 3, per_group, 1, 5, 7, generator=gen)
    src = torch.randn(2, 3, per_group, 6, 5, 7, generator=gen)
    torch.testing.assert_close(group_correlation_fast(ref, src), group_correlation_plain(ref, src),
                               rtol=1e-6, atol=1e-6)


def test_the_checkpointed_mlp_gives_the_plain_values_and_gradients():
    torch.manual_seed(0)
    module = DMModule(64, shared=True)
    x = torch.randn(2, 4, 10, 64)
    values, grads = [], []
    for name in ("mlp_plain", "mlp_fast"):
        leaf = x.clone().requires_grad_()
        out = getattr(module, name)(leaf)
        out.square().sum().backward()
        values.append(out.detach())
        grads.append([leaf.grad, *(p.grad.clone() for p in module.mlp.parameters())])
        module.zero_grad()
    torch.testing.assert_close(values[0], values[1], rtol=0, atol=0)
    for a, b in zip(*grads):
        torch.testing.assert_close(a, b, rtol=1e-6, atol=1e-7)


def small_network():
    torch.manual_seed(0)
    net = MVSMambaNet(aggregation=functools.partial(MambaAggregation, dm_scales=(0,), sdm_scales=(1,)))
    gen = torch.Generator().manual_seed(1)
    imgs = torch.rand(1, 3, 3, 64, 64, generator=gen)
    proj = {}
    for stage, scale in zip(("stage1", "stage2", "stage3", "stage4"), (1 / 8, 1 / 4, 1 / 2, 1)):
        m = torch.zeros(1, 3, 2, 4, 4)
        m[:, :, 0] = torch.eye(4)
        m[0, 1:, 0, 0, 3] = torch.tensor([20.0, -20.0])
        m[:, :, 1, :3, :3] = torch.tensor([[80.0, 0, 32], [0, 80.0, 32], [0, 0, 1]])
        m[:, :, 1, :2] *= scale
        m[:, :, 1, 3, 3] = 1
        proj[stage] = m
    return net, (imgs, proj, torch.tensor([[400.0, 900.0]]))


def test_the_whole_network_with_every_fast_path_off_computes_the_same():
    # the channels-last FPN, the per-sample upsample-add, the per-channel correlation and the regularizer's slices
    # in inference; the checkpointed MLP in training
    net, inputs = small_network()
    net.eval()
    with torch.no_grad():
        fast = net(*inputs)
        with fast_paths.plain_only():
            assert not fast_paths.enabled()
            plain = net(*inputs)
    assert fast_paths.enabled()
    for stage in ("stage1", "stage2", "stage3", "stage4"):
        torch.testing.assert_close(fast[stage]["attn_weight"], plain[stage]["attn_weight"], rtol=1e-4, atol=1e-5)
    # training in float64, where rounding cannot flip a stage's winner: the channels-last FPN, the checkpointed MLP
    net = net.double().train()
    inputs = (inputs[0].double(), {k: v.double() for k, v in inputs[1].items()}, inputs[2].double())
    grads = []
    for context in (fast_paths.plain_only, torch.enable_grad):
        with context():
            net(*inputs)["stage4"]["attn_weight"].square().mean().backward()
        grads.append({n: p.grad.clone() for n, p in net.named_parameters() if p.grad is not None})
        net.zero_grad()
    assert grads[0].keys() == grads[1].keys()
    for name, grad in grads[0].items():
        torch.testing.assert_close(grads[1][name], grad, rtol=1e-9, atol=1e-12, msg=name)


# ----------------------------------------------------------------------------------------------- the FPN sum

@pytest.mark.parametrize("channels_last", [False, True], ids=["channels-first", "channels-last"])
def test_the_decoder_sum_without_autograd_equals_the_whole_tensor_sum(channels_last):
    # the FPN adds the upsampled coarser level one sample at a time when nothing needs gradients (no full-size
    # temporary); the same operations per sample, so the same bits, as the whole-tensor sum under autograd
    from mvsmamba.models.fpn import _upsample2, add_upsampled_

    generator = torch.Generator().manual_seed(0)
    coarse = torch.randn(3, 4, 5, 6, generator=generator)
    target = torch.randn(3, 4, 10, 12, generator=generator)
    if channels_last:
        coarse, target = (t.contiguous(memory_format=torch.channels_last) for t in (coarse, target))
    expected = target + _upsample2(coarse)
    with torch.no_grad():
        out = add_upsampled_(target.clone(), coarse)
    assert torch.equal(out, expected)
    leaf, base = coarse.clone().requires_grad_(), target.clone().requires_grad_()
    summed = add_upsampled_(base * 1.0, leaf)
    assert torch.equal(summed, expected)
    summed.square().sum().backward()
    reference_leaf = coarse.clone().requires_grad_()
    (target + _upsample2(reference_leaf)).square().sum().backward()
    assert torch.equal(leaf.grad, reference_leaf.grad) and torch.equal(base.grad, 2 * expected)


# ----------------------------------------------------------------------------------------------- DCN

def _deformable_inputs(shape, offsets):
    n, c, h, w = shape
    gen = torch.Generator().manual_seed(0)
    x = torch.randn(n, c, h, w, generator=gen, dtype=torch.float64)
    weight = torch.randn(6, c, 3, 3, generator=gen, dtype=torch.float64)
    bias = torch.randn(6, generator=gen, dtype=torch.float64)
    offset = {"zero": torch.zeros(n, 18, h, w, dtype=torch.float64),
              "integer": (2 * torch.randn(n, 18, h, w, generator=gen, dtype=torch.float64)).round(),
              "fractional": 3 * torch.randn(n, 18, h, w, generator=gen, dtype=torch.float64)}[offsets]
    mask = torch.rand(n, 9, h, w, generator=gen, dtype=torch.float64)
    return [t.requires_grad_() for t in (x, offset, weight, bias, mask)]


@pytest.mark.parametrize("offsets", ["zero", "integer", "fractional"])
@pytest.mark.parametrize("shape", [(2, 8, 13, 17), (1, 4, 1, 5), (1, 3, 6, 1)], ids=["13x17", "1x5", "6x1"])
def test_gathered_deformable_conv_equals_torchvision_values_and_gradients(shape, offsets):
    # the CPU path against torchvision's kernel in float64: output and the gradients of all five inputs. Integer
    # coordinates (zero offsets: every layer at initialisation) take torchvision's one-sided slope; fractional
    # offsets of 3 px reach far outside the image, whose corners read zeros
    from torchvision.ops import deform_conv2d

    from mvsmamba.models.aggregation.dcn import gathered_deform_conv2d

    inputs = _deformable_inputs(shape, offsets)
    grad_out = torch.randn(shape[0], 6, shape[2], shape[3], generator=torch.Generator().manual_seed(1), dtype=torch.float64)
    results = []
    for conv in (lambda x, o, w, b, m: deform_conv2d(x, o, w, b, padding=(1, 1), mask=m),
                 lambda x, o, w, b, m: gathered_deform_conv2d(x, o, w, b, 1, m)):
        for t in inputs:
            t.grad = None
        out = conv(*inputs)
        out.backward(grad_out)
        results.append([out.detach()] + [t.grad.clone() for t in inputs])
    for name, expected, actual in zip(["output", "x", "offset", "weight", "bias", "mask"], *results):
        assert (actual - expected).abs().max() <= 1e-12 * max(1.0, float(expected.abs().max())), name
    assert results[0][2].abs().max() > 0  # the offsets' gradient is exercised, not zero everywhere


def test_deformable_heads_take_the_gathered_path_on_the_cpu_in_training_and_inference(monkeypatch):
    import mvsmamba.models.aggregation.dcn as dcn

    calls = []
    original = dcn.gathered_deform_conv2d
    monkeypatch.setattr(dcn, "gathered_deform_conv2d", lambda *a: calls.append(1) or original(*a))
    layer = dcn.ModulatedDeformConv(4, 4)
    torch.nn.init.normal_(layer.conv_offset_mask.weight, std=0.3)  # offsets and masks that vary per pixel
    x = torch.randn(1, 4, 8, 8)
    with torch.no_grad():
        inference = layer(x)
    training = layer(x)
    assert len(calls) == 2 and training.requires_grad
    training.square().sum().backward()
    fast_grads = [p.grad.clone() for p in layer.parameters()]
    layer.zero_grad()
    with fast_paths.plain_only():
        plain = layer(x)
        plain.square().sum().backward()
    assert len(calls) == 2  # switched off: torchvision's kernel
    torch.testing.assert_close(inference, plain.detach(), rtol=1e-5, atol=1e-5)
    torch.testing.assert_close(training.detach(), plain.detach(), rtol=1e-5, atol=1e-5)
    for fast, p in zip(fast_grads, layer.parameters()):
        torch.testing.assert_close(fast, p.grad, rtol=1e-4, atol=1e-4)
