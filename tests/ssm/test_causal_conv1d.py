"""The causal depth-wise convolution (+ silu) of the Mamba blocks: every backend held to the padded F.conv1d in
float64, forward and backward, around the edges of the kernel width; dispatch and errors."""
from __future__ import annotations


import pytest
import torch
import torch.nn.functional as F

from mvsmamba.ssm import causal_conv1d, cpu_kernel

needs_kernel = pytest.mark.skipif(cpu_kernel.load() is None, reason=f"no cpu kernel: {cpu_kernel.unavailable_reason()}")
BACKENDS = ["torch", pytest.param("cpu", marks=needs_kernel)]


def reference(x, weight, bias, activation):
    """The definition: zero-pad K - 1 steps on the left, depth-wise F.conv1d, then the activation."""
    width = weight.shape[-1]
    out = F.conv1d(F.pad(x, (width - 1, 0)), weight[:, None], bias, groups=x.shape[1])
    return F.silu(out) if activation == "silu" else out


def make(batch=2, channels=5, length=37, width=4, bias=True, dtype=torch.float32, seed=0):
    generator = torch.Generator().manual_seed(seed)
    x = torch.randn(batch, channels, length, generator=generator, dtype=torch.float64)
    weight = torch.randn(channels, width, generator=generator, dtype=torch.float64) / width ** 0.5
    b = torch.randn(channels, generator=generator, dtype=torch.float64) if bias else None
    return [t if t is None else t.to(dtype) for t in (x, weight, b)]


def grads_of(function, x, weight, bias, upstream):
    leaves = [t.detach().clone().requires_grad_() for t in (x, weight, bias) if t is not None]
    args = leaves if bias is not None else [*leaves, None]
    out = function(*args)
    return out.detach(), torch.autograd.grad((out * upstream).sum(), leaves)


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("activation", [None, "silu"])
@pytest.mark.parametrize("bias", [True, False])
@pytest.mark.parametrize("width, length", [(4, 1), (4, 3), (4, 4), (4, 37), (1, 9), (2, 16), (7, 70), (16, 33)])
def test_forward_and_gradients_match_the_padded_convolution(backend, activation, bias, width, length):
    x, weight, b = make(length=length, width=width, bias=bias)
    upstream = torch.randn(x.shape, generator=torch.Generator().manual_seed(1))
    as_double = [t if t is None else t.double() for t in (x, weight, b)]
    expected, expected_grads = grads_of(lambda *a: reference(*a, activation), *as_double, upstream.double())
    out, grads = grads_of(lambda *a: causal_conv1d(*a, activation=activation, backend=backend), x, weight, b,
                          upstream)
    assert out.dtype == torch.float32
    torch.testing.assert_close(out.double(), expected, rtol=1e-5, atol=1e-6)
    for actual, wanted in zip(grads, expected_grads):
        torch.testing.assert_close(actual.double(), wanted, rtol=1e-5, atol=1e-5)
    with torch.no_grad():  # the torch backend's other branch (F.conv1d)
        torch.testing.assert_close(causal_conv1d(x, weight, b, activation, backend=backend).double(), expected,
                                   rtol=1e-5, atol=1e-6)


@pytest.mark.parametrize("backend", BACKENDS)
def test_float64_is_exact_to_rounding(backend):
    x, weight, b = make(length=200, dtype=torch.float64)
    upstream = torch.randn(x.shape, dtype=torch.float64, generator=torch.Generator().manual_seed(1))
    expected, expected_grads = grads_of(lambda *a: reference(*a, "silu"), x, weight, b, upstream)
    out, grads = grads_of(lambda *a: causal_conv1d(*a, activation="silu", backend=backend), x, weight, b, upstream)
    assert out.dtype == torch.float64
    torch.testing.assert_close(out, expected, rtol=1e-12, atol=1e-12)
    for actual, wanted in zip(grads, expected_grads):
        torch.testing.assert_close(actual, wanted, rtol=1e-11, atol=1e-11)


@pytest.mark.parametrize("grad", [False, True], ids=["inference", "autograd"])
@pytest.mark.parametrize("autocast", [False, True], ids=["plain", "autocast"])
@pytest.mark.parametrize("backend", BACKENDS)
def test_a_half_precision_x_with_a_float32_weight_comes_out_in_x_dtype(backend, grad, autocast):
    # as under autocast: x from a bf16 projection, the module's float32 weight; computed in float32 and rounded once
    # (so within one bf16 rounding of the float64 result), by the kernel too
    x, weight, b = make(length=50)
    half = x.bfloat16()
    with torch.set_grad_enabled(grad), torch.autocast("cpu", dtype=torch.bfloat16, enabled=autocast):
        out = causal_conv1d(half.requires_grad_(grad), weight.requires_grad_(grad), b, "silu", backend=backend)
    assert out.dtype == torch.bfloat16
    expected = reference(half.double(), weight.double(), b.double(), "silu")
    torch.testing.assert_close(out.double(), expected, rtol=2 ** -8, atol=1e-6)
    if grad:
        out.float().sum().backward()
        assert half.grad.dtype == torch.bfloat16 and weight.grad.dtype == torch.float32
        assert torch.isfinite(weight.grad).all()


def test_the_nn_conv1d_weight_layout_is_accepted():
    conv = torch.nn.Conv1d(6, 6, 4, groups=6, padding=3)
    x = torch.randn(2, 6, 29)
    with torch.no_grad():
        torch.testing.assert_close(causal_conv1d(x, conv.weight, conv.bias), conv(x)[..., :29], rtol=1e-5, atol=1e-6)


@needs_kernel
def test_auto_runs_the_kernel_where_it_applies_and_torch_elsewhere(kernel_calls):
    calls = kernel_calls
    x, weight, b = make()
    causal_conv1d(x, weight, b, "silu")
    assert calls == [("causal_conv1d_forward_f32", 0)]
    for args in [(x.bfloat16(), weight.bfloat16(), b.bfloat16()),  # no bf16 kernel
                 make(width=17)]:  # wider than the kernel's buffers
        out = causal_conv1d(*args, activation="silu")
        torch.testing.assert_close(out.double(), reference(*[t.double() for t in args], "silu"), rtol=2e-2, atol=2e-2)
    assert calls == [("causal_conv1d_forward_f32", 0)]


def test_without_the_kernel_auto_falls_back_and_cpu_says_why(monkeypatch):
    monkeypatch.setattr(cpu_kernel, "load", lambda: None)
    x, weight, b = make()
    torch.testing.assert_close(causal_conv1d(x, weight, b, "silu"),
                               causal_conv1d(x, weight, b, "silu", backend="torch"), rtol=0, atol=0)
    with pytest.raises(ValueError, match="backend 'cpu' needs the compiled kernel"):
        causal_conv1d(x, weight, b, backend="cpu")


@pytest.mark.parametrize("call, message", [
    (lambda x, w, b: causal_conv1d(x[0], w, b), r"x must be \(batch, channels, L\)"),
    (lambda x, w, b: causal_conv1d(x, w[:4], b), r"weight must be \(channels=5, K\)"),
    (lambda x, w, b: causal_conv1d(x, w[:, None, None], b), r"weight must be"),
    (lambda x, w, b: causal_conv1d(x, w, b[:3]), r"bias must be \(channels,\) = \(5,\)"),
    (lambda x, w, b: causal_conv1d(x, w, b, activation="relu"), "activation must be None or 'silu'"),
    (lambda x, w, b: causal_conv1d(x, w, b, backend="cuda"), "unknown backend 'cuda'"),
])
def test_bad_arguments_raise_clear_errors(call, message):
    with pytest.raises(ValueError, match=message):
        call(*make())
