"""The cost regularizer's 2-D path (the hypotheses folded into the batch)
against PyTorch's own Conv3d/ConvTranspose3d modules: outputs, gradients and batch-norm statistics."""
from __future__ import annotations

import copy

import pytest
import torch

import mvsmamba.models.regularizer as regularizer
from mvsmamba.models.regularizer import CostRegularizer


def run(module, volume, monkeypatch, slices: bool):
    """Logits, the gradients of a fixed projection of them (input and every parameter) and the BN buffers after
    one training forward, through the slices or through PyTorch's own 3-D modules."""
    monkeypatch.setattr(regularizer, "_slices_apply", lambda *a: False)
    module = copy.deepcopy(module).train()
    x = volume.clone().requires_grad_()
    logits = module.forward_slices(x) if slices else module(x)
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
