"""Scan arguments, the gradients of a projection of the outputs, and a backend held to the sequential reference:
what every scan test compares."""
from __future__ import annotations

import torch

from mvsmamba.ssm import selective_scan_reference
from mvsmamba.ssm.scan_backends import selective_scan_chunked, selective_scan_cpu

INPUT_NAMES = ("u", "delta", "A", "B", "C", "D", "z", "delta_bias")

#: the fast backends, each held to the reference's results forward and backward
FAST_BACKENDS = ("chunked", "cpu")
def fast_scan(backend, chunk_length=None):
    """The scan function of a fast backend (chunk_length applies to "chunked" only)."""
    if backend == "cpu":
        return selective_scan_cpu
    return lambda **kw: selective_scan_chunked(**kw, chunk_length=chunk_length)


def make_inputs(batch=2, dim=4, length=37, d_state=3, *, groups=None, c_groups="same", use_z=True, use_D=True,
                use_bias=True, delta_scale=0.5, a_scale=2.0, dtype=torch.float32, seed=0):
    """Random scan arguments; delta positive (scaled by delta_scale), A in [-a_scale, 0)."""
    gen = torch.Generator().manual_seed(seed)

    def randn(*shape):
        return torch.randn(*shape, generator=gen, dtype=dtype)

    def bc_shape(g):
        return (batch, d_state, length) if g is None else (batch, g, d_state, length)

    c_groups = groups if c_groups == "same" else c_groups
    return {
        "u": randn(batch, dim, length),
        "delta": delta_scale * torch.rand(batch, dim, length, generator=gen, dtype=dtype),
        "A": -a_scale * (0.05 + torch.rand(dim, d_state, generator=gen, dtype=dtype)),
        "B": randn(*bc_shape(groups)),
        "C": randn(*bc_shape(c_groups)),
        "D": randn(dim) if use_D else None,
        "z": randn(batch, dim, length) if use_z else None,
        "delta_bias": 0.1 * randn(dim) if use_bias else None,
    }


def run_with_grads(fn, inputs, *, delta_softplus, return_last_state=True, seed=1, **kwargs):
    """Outputs of fn and the gradients of a random projection of them with respect to every given input."""
    leaves = {k: v.clone().requires_grad_() for k, v in inputs.items() if v is not None}
    args = {k: leaves.get(k) for k in INPUT_NAMES}
    out = fn(**args, delta_softplus=delta_softplus, return_last_state=return_last_state, **kwargs)
    outputs = out if return_last_state else (out,)
    gen = torch.Generator().manual_seed(seed)
    loss = sum((o * torch.randn(o.shape, generator=gen, dtype=o.dtype).to(o.device)).sum() for o in outputs)
    grads = torch.autograd.grad(loss, list(leaves.values()))
    return [o.detach() for o in outputs], dict(zip(leaves, grads))


def assert_matches(actual, expected, rel=2e-5, what=""):
    """|actual - expected| <= rel * max|expected| elementwise: float32 rounding of sums of many terms."""
    assert actual.shape == expected.shape, what
    assert actual.dtype == expected.dtype, what
    scale = expected.abs().max().item() + 1e-12
    error = (actual - expected).abs().max().item()
    assert error <= rel * scale, f"{what}: max error {error:.3e} vs scale {scale:.3e}"


def compare_backends(inputs, *, delta_softplus=True, return_last_state=True, chunk_length=None, rel=2e-5,
                     backend="chunked"):
    ref_out, ref_grads = run_with_grads(selective_scan_reference, inputs, delta_softplus=delta_softplus,
                                        return_last_state=return_last_state)
    out, grads = run_with_grads(fast_scan(backend, chunk_length), inputs, delta_softplus=delta_softplus,
                                return_last_state=return_last_state)
    for k, (actual, expected) in enumerate(zip(out, ref_out)):
        assert_matches(actual, expected, rel, what=("y", "last_state")[k])
    assert grads.keys() == ref_grads.keys()
    for name in grads:
        assert_matches(grads[name], ref_grads[name], rel, what=f"grad {name}")
