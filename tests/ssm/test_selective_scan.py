"""The selective scan: the chunked and cpu (C++ kernel) backends against the sequential reference, dtypes,
dispatch and errors."""
from __future__ import annotations

import os
import shutil

import pytest
import torch
from helpers.scans import (
    FAST_BACKENDS,
    INPUT_NAMES,
    assert_matches,
    compare_backends,
    fast_scan,
    make_inputs,
    run_with_grads,
)

from mvsmamba.ssm import (
    _external,
    available_backends,
    cpu_kernel,
    selective_scan,
    selective_scan_reference,
)
from mvsmamba.ssm.scan_backends import (
    default_chunk_length,
    selective_scan_chunked,
    selective_scan_cpu,
)

# the package exports the function selective_scan under the module's name, so fetch the module itself
from mvsmamba.ssm import scan_backends as scan_module

needs_kernel = pytest.mark.skipif(cpu_kernel.load() is None, reason=f"no cpu kernel: {cpu_kernel.unavailable_reason()}")
fast_backends = pytest.mark.parametrize(
    "backend", [pytest.param(b, marks=needs_kernel) if b == "cpu" else b for b in FAST_BACKENDS])



@pytest.mark.parametrize(
    "length, chunk_length",
    [(1, None), (37, None), (37, 8), (200, 64), (200, 1), (61, 61)],
    ids=["L1", "L37-auto", "L37-T8-ragged", "L200-T64-ragged", "L200-T1", "L61-one-chunk"],
)
def test_chunked_matches_reference_with_all_options(length, chunk_length):
    compare_backends(make_inputs(length=length), chunk_length=chunk_length)


@needs_kernel
@pytest.mark.parametrize("length", [1, 7, 8, 64, 65, 203])
@pytest.mark.parametrize("d_state", [3, 16])
def test_cpu_kernel_matches_reference_with_all_options(length, d_state):
    # N = 16 takes the kernel's vectorised path, whose read-out sums 8 steps at a time; lengths around 8 and the
    # 64-step checkpoint chunks cover its partial groups and partial chunks
    compare_backends(make_inputs(length=length, d_state=d_state), backend="cpu")


@fast_backends
def test_fast_backends_match_reference_on_a_long_sequence(backend):
    # several thousand steps: the chunk carry is exercised ~40 times and the states accumulate
    inputs = make_inputs(batch=1, dim=3, length=3000, d_state=4, delta_scale=0.05, a_scale=0.5)
    assert 3000 % default_chunk_length(3000) != 0
    compare_backends(inputs, backend=backend)


@pytest.mark.parametrize(
    "options",
    [
        dict(use_z=False, use_D=False, use_bias=False),
        dict(use_z=False),
        dict(use_D=False, use_bias=False),
        dict(groups=2),
        dict(groups=4, c_groups=None),
        dict(groups=2, c_groups=4),
    ],
    ids=["bare", "no-z", "no-D-no-bias", "grouped-BC", "grouped-B-only", "different-groups"],
)
@pytest.mark.parametrize("delta_softplus", [False, True])
@fast_backends
def test_fast_backends_match_reference_across_options(options, delta_softplus, backend):
    inputs = make_inputs(dim=8, length=45, **options)
    compare_backends(inputs, delta_softplus=delta_softplus, chunk_length=7, backend=backend)
    compare_backends(inputs, delta_softplus=delta_softplus, return_last_state=False, backend=backend)
    inputs16 = make_inputs(dim=8, length=45, d_state=16, **options)
    compare_backends(inputs16, delta_softplus=delta_softplus, backend=backend)


def test_grouped_B_uses_group_d_over_dim_per_group():
    # channels 0-1 read group 0 and channels 2-3 group 1: same as handing every channel its own copy
    inputs = make_inputs(dim=4, length=20, groups=2, use_z=False)
    per_channel = dict(inputs, B=inputs["B"].repeat_interleave(2, dim=1), C=inputs["C"].repeat_interleave(2, dim=1))
    grouped = selective_scan_chunked(**inputs)
    expanded = selective_scan_chunked(**per_channel)
    torch.testing.assert_close(grouped, expanded)
    # channel 0 alone, with the ungrouped layout and group 0's B, C
    single = {k: v for k, v in inputs.items() if v is not None}
    single.update(u=inputs["u"][:, :1], delta=inputs["delta"][:, :1], A=inputs["A"][:1], D=inputs["D"][:1],
                  delta_bias=inputs["delta_bias"][:1], B=inputs["B"][:, 0], C=inputs["C"][:, 0])
    torch.testing.assert_close(selective_scan_reference(**single), grouped[:, :1])


def test_recurrence_by_hand_for_one_channel_and_state():
    # h_0 = d0 b0 u0, h_1 = exp(d1 a) h_0 + d1 b1 u1, y_t = c_t h_t + D u_t, times silu(z_t)
    u, delta, b, c, z = [torch.tensor([[[x, y]]]) for x, y in ((1.0, 2.0), (0.5, 0.25), (3.0, -1.0), (2.0, 4.0),
                                                                (0.3, -0.7))]
    A, D = torch.tensor([[-2.0]]), torch.tensor([0.5])
    h0 = torch.tensor(0.5 * 3.0 * 1.0)
    h1 = torch.exp(torch.tensor(0.25 * -2.0)) * h0 + 0.25 * -1.0 * 2.0
    expected = torch.stack([2.0 * h0 + 0.5 * 1.0, 4.0 * h1 + 0.5 * 2.0]) * torch.nn.functional.silu(z[0, 0])
    for backend in ("reference", *FAST_BACKENDS):
        y, last = selective_scan(u, delta, A, b, c, D, z=z, return_last_state=True, backend=backend)
        torch.testing.assert_close(y[0, 0], expected)
        torch.testing.assert_close(last[0, 0, 0], h1)


def test_chunk_length_does_not_change_the_result():
    inputs = make_inputs(dim=4, length=100)
    expected = selective_scan_reference(**inputs, delta_softplus=True)
    for chunk_length in (1, 3, 10, 33, 99, 100, 1000):
        actual = selective_scan_chunked(**inputs, delta_softplus=True, chunk_length=chunk_length)
        assert_matches(actual, expected, what=f"T={chunk_length}")


def test_backward_in_chunk_groups_matches_single_group(monkeypatch):
    # a tiny buffer budget forces the backward to rescan the chunks in many groups
    inputs = make_inputs(dim=4, length=90, groups=2)
    _, grads_one_group = run_with_grads(selective_scan_chunked, inputs, delta_softplus=True, chunk_length=9)
    monkeypatch.setattr(scan_module, "_BACKWARD_BUFFER_ELEMENTS", 1)
    _, grads_many_groups = run_with_grads(selective_scan_chunked, inputs, delta_softplus=True, chunk_length=9)
    for name in grads_one_group:
        torch.testing.assert_close(grads_many_groups[name], grads_one_group[name], rtol=1e-6, atol=1e-6)


@fast_backends
def test_gradient_through_last_state_only(backend):
    inputs = {k: v.clone().requires_grad_() for k, v in make_inputs(length=30).items() if v is not None}
    grads = {}
    for name, fn in (("reference", selective_scan_reference), (backend, fast_scan(backend))):
        _, last = fn(**inputs, delta_softplus=True, return_last_state=True)
        grads[name] = torch.autograd.grad(last.square().sum(), [inputs[k] for k in ("u", "delta", "A", "B")])
    for actual, expected in zip(grads[backend], grads["reference"]):
        assert_matches(actual, expected)


@pytest.mark.parametrize("backend", ["reference", "chunked", pytest.param("cpu", marks=needs_kernel)])
@pytest.mark.parametrize("groups", [None, 2])
def test_gradcheck_float64(backend, groups):
    inputs = make_inputs(batch=2, dim=4, length=6, d_state=3, groups=groups, dtype=torch.float64)
    names = [k for k in INPUT_NAMES if inputs[k] is not None]
    leaves = [inputs[k].clone().requires_grad_() for k in names]
    scan = {"reference": selective_scan_reference, "chunked": selective_scan_chunked, "cpu": selective_scan_cpu}[backend]
    extra = {"chunk_length": 4} if backend == "chunked" else {}  # 6 = 4 + 2: a padded last chunk

    def fn(*tensors):
        return scan(**dict(zip(names, tensors)), delta_softplus=True, return_last_state=True, **extra)

    assert torch.autograd.gradcheck(fn, leaves, eps=1e-6, atol=1e-7)


@fast_backends
def test_large_decay_stays_finite_and_matches(backend):
    # |delta * A| up to ~160 per step: exp(+160) overflows float32, so a scan that ever forms
    # exp(-cumsum) or a ratio of cumulative products would produce inf/nan here
    inputs = make_inputs(batch=2, dim=4, length=1500, d_state=16, use_bias=False, delta_scale=0.0, a_scale=0.0)
    gen = torch.Generator().manual_seed(5)
    inputs["delta"] = 5.0 + torch.rand(inputs["u"].shape, generator=gen)
    inputs["A"] = -16.0 * (1.0 + torch.rand(inputs["A"].shape, generator=gen))
    ref_out, ref_grads = run_with_grads(selective_scan_reference, inputs, delta_softplus=False)
    out, grads = run_with_grads(fast_scan(backend), inputs, delta_softplus=False)
    for actual, expected in zip(out, ref_out):
        assert torch.isfinite(actual).all()
        assert_matches(actual, expected)
    for name in grads:
        assert torch.isfinite(grads[name]).all(), name
        assert_matches(grads[name], ref_grads[name], what=name)


@fast_backends
def test_slow_decay_over_a_long_sequence_accumulates_like_the_reference(backend):
    # exp(delta A) ~ 0.9999: the state integrates ~all 2000 inputs, a test of error growth across chunks
    inputs = make_inputs(batch=1, dim=2, length=2000, d_state=2, use_bias=False, delta_scale=0.01, a_scale=0.01)
    inputs["u"] = inputs["u"].abs() + 1.0
    compare_backends(inputs, delta_softplus=False, rel=1e-5, backend=backend)


@fast_backends
def test_dtypes(backend):
    scan = fast_scan(backend)
    inputs = make_inputs(length=20)
    y32, last32 = scan(**inputs, return_last_state=True)
    assert y32.dtype == torch.float32 and last32.dtype == torch.float32
    # float64 inputs are computed in float64, not rounded through float32
    inputs64 = {k: v.double() for k, v in inputs.items()}
    y64 = scan(**inputs64)
    ref64 = selective_scan_reference(**inputs64)
    assert y64.dtype == torch.float64
    torch.testing.assert_close(y64, ref64, rtol=1e-12, atol=1e-12)
    # half precision in, float32 arithmetic, half precision out
    inputs16 = {k: v.to(torch.bfloat16) for k, v in inputs.items()}
    y16 = scan(**inputs16)
    assert y16.dtype == torch.bfloat16
    expected = scan(**{k: v.float() for k, v in inputs16.items()}).to(torch.bfloat16)
    torch.testing.assert_close(y16, expected, rtol=0, atol=0)


def test_empty_sequence():
    inputs = make_inputs(length=0)
    for backend in ("reference", *FAST_BACKENDS):
        y, last = selective_scan(**inputs, return_last_state=True, backend=backend)
        assert y.shape == (2, 4, 0) and torch.equal(last, torch.zeros(2, 4, 3))


def test_auto_backend_on_cpu_is_the_kernel_and_backends_are_listed():
    inputs = make_inputs(length=50)
    torch.testing.assert_close(selective_scan(**inputs), selective_scan_cpu(**inputs), rtol=0, atol=0)
    backends = available_backends()
    assert {"reference", "chunked"} <= set(backends)
    assert ("cpu" in backends) == (cpu_kernel.load() is not None)
    has_kernel = torch.cuda.is_available() and _external.cuda_selective_scan() is not None
    assert ("cuda" in backends) == has_kernel


def test_unknown_backend_lists_the_valid_ones():
    with pytest.raises(ValueError, match="unknown backend 'pallas'.*reference.*chunked.*cpu.*triton.*cuda"):
        selective_scan(**make_inputs(length=5), backend="pallas")


def test_cuda_backend_refuses_cpu_tensors_or_missing_kernel():
    with pytest.raises((RuntimeError, ValueError), match="cuda|mamba-ssm"):
        selective_scan(**make_inputs(length=5), backend="cuda")


@pytest.mark.parametrize(
    "change, message",
    [
        (lambda x: x.update(u=x["u"][0]), r"u must be \(batch, dim, L\)"),
        (lambda x: x.update(delta=x["delta"][:, :, :-1]), "delta must have u's shape"),
        (lambda x: x.update(z=x["z"][:1]), "z must have u's shape"),
        (lambda x: x.update(A=x["A"][:-1]), r"A must be \(dim=4, N\)"),
        (lambda x: x.update(A=x["A"][None]), r"A must be \(dim=4, N\)"),
        (lambda x: x.update(B=x["B"][:, :-1]), r"B must be \(batch, N, L\)"),
        (lambda x: x.update(C=x["C"][..., :-1]), r"C must be \(batch, N, L\)"),
        (lambda x: x.update(B=x["B"][:, None].expand(-1, 3, -1, -1)), "G dividing dim=4"),
        (lambda x: x.update(C=x["C"][None, None]), r"C must be \(batch, N, L\) or \(batch, G, N, L\)"),
        (lambda x: x.update(D=x["D"][:-1]), r"D must be \(dim,\)"),
        (lambda x: x.update(delta_bias=x["delta_bias"][None]), r"delta_bias must be \(dim,\)"),
        (lambda x: x.update(A=x["A"].to(torch.complex64)), "A must be a real floating-point"),
        (lambda x: x.update(u=x["u"].long()), "u must be a real floating-point"),
    ],
)
@pytest.mark.parametrize("backend", ["reference", *FAST_BACKENDS])
def test_bad_shapes_raise_clear_errors(change, message, backend):
    inputs = make_inputs(dim=4, length=10)
    change(inputs)
    with pytest.raises(ValueError, match=message):
        selective_scan(**inputs, backend=backend)


@pytest.mark.skipif(shutil.which("g++") is None or os.environ.get("MVSMAMBA_CPU_KERNEL") == "0",
                    reason="no C++ compiler, or the kernel switched off")
def test_cpu_kernel_builds_where_a_compiler_is():
    # with g++ on PATH a fallback to the PyTorch scan would hide a broken kernel: it must load
    assert cpu_kernel.load() is not None, cpu_kernel.unavailable_reason()
    assert cpu_kernel.build().exists()


def test_cpu_backend_falls_back_to_chunked_without_the_kernel(monkeypatch):
    monkeypatch.setattr(cpu_kernel, "load", lambda: None)
    inputs = make_inputs(length=30)
    torch.testing.assert_close(selective_scan_cpu(**inputs), selective_scan_chunked(**inputs), rtol=0, atol=0)
    assert "cpu" not in available_backends()


needs_cuda = pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")


@pytest.mark.gpu
@needs_cuda
def test_chunked_on_cuda_matches_reference():
    inputs = make_inputs(batch=2, dim=16, length=300, d_state=16, groups=2)
    compare_backends({k: v.cuda() for k, v in inputs.items()}, chunk_length=None, rel=5e-5)


@pytest.mark.gpu
@needs_cuda
@pytest.mark.skipif(_external.cuda_selective_scan() is None, reason="needs mamba-ssm")
@pytest.mark.parametrize("groups", [None, 2])
def test_mamba_ssm_kernel_matches_chunked(groups):
    inputs = {k: v.cuda() for k, v in make_inputs(batch=2, dim=32, length=500, d_state=16, groups=groups).items()}
    kernel_out, kernel_grads = run_with_grads(
        lambda **kw: selective_scan(**kw, backend="cuda"), inputs, delta_softplus=True)
    out, grads = run_with_grads(selective_scan_chunked, inputs, delta_softplus=True)
    for actual, expected in zip(kernel_out, out):
        assert_matches(actual, expected, rel=1e-4)
    for name in grads:
        assert_matches(kernel_grads[name], grads[name], rel=1e-3, what=name)
    # and "auto" picks the kernel for CUDA tensors
    torch.testing.assert_close(selective_scan(**inputs), selective_scan(**inputs, backend="cuda"))
