"""The C++ kernel's float32 forward with channels in the vector lanes (16 channels per AVX-512 register, 8 per AVX2
one), held to the sequential reference: ragged tiles and chunks, every option, extreme arguments, and the AVX2 and
plain builds of the same source compiled on this machine."""
from __future__ import annotations

import importlib
import json
import os
import subprocess
import sys

import pytest
import torch

from mvsmamba.ssm import cpu_kernel, selective_scan_reference
from mvsmamba.ssm.selective_scan import selective_scan_cpu

from test_selective_scan import assert_matches, compare_backends, make_inputs

scan_module = importlib.import_module("mvsmamba.ssm.selective_scan")
pytestmark = pytest.mark.skipif(cpu_kernel.load() is None, reason=f"no cpu kernel: {cpu_kernel.unavailable_reason()}")


@pytest.fixture
def kernel_calls(monkeypatch):
    """The kernel functions the scan called, with the status each returned."""
    calls = []
    original = scan_module._kernel_status

    def spy(function, *args):
        status = original(function, *args)
        calls.append((function, status))
        return status

    monkeypatch.setattr(scan_module, "_kernel_status", spy)
    return calls


def lanes_ran(calls) -> bool:
    return ("forward_lanes_f32", 0) in calls


@pytest.mark.parametrize("length", [1, 15, 16, 17, 64, 65, 203])
def test_lanes_forward_and_gradients_match_reference(length, kernel_calls):
    # 32 channels in 2 groups: whole vectors of channels per group at both widths; lengths around the 8/16-step
    # transpose tiles and the 64-step chunks
    compare_backends(make_inputs(dim=32, length=length, d_state=16, groups=2), backend="cpu")
    assert lanes_ran(kernel_calls)


@pytest.mark.parametrize(
    "options",
    [dict(use_z=False, use_D=False, use_bias=False), dict(use_z=False), dict(groups=None), dict(groups=4, c_groups=2)],
    ids=["bare", "no-z", "shared-BC", "different-groups"],
)
@pytest.mark.parametrize("delta_softplus", [False, True])
def test_lanes_forward_across_options(options, delta_softplus, kernel_calls):
    inputs = make_inputs(dim=64, length=70, d_state=16, **{"groups": 2, **options})
    compare_backends(inputs, delta_softplus=delta_softplus, backend="cpu")
    compare_backends(inputs, delta_softplus=delta_softplus, return_last_state=False, backend="cpu")
    assert lanes_ran(kernel_calls)


def test_shapes_the_lanes_do_not_take_fall_back_to_the_per_channel_loop(kernel_calls):
    # 8 channels per group is less than one AVX-512 vector: the per-channel path, with the same results
    inputs = make_inputs(dim=24, length=40, d_state=16, groups=3)
    compare_backends(inputs, backend="cpu")
    assert ("forward_f32", 0) in kernel_calls


def extreme_inputs():
    """Decays far below the float range, softplus far into both tails and past its threshold, z in the
    saturated range of the sigmoid."""
    inputs = make_inputs(batch=1, dim=32, length=300, d_state=16, groups=2, seed=3)
    gen = torch.Generator().manual_seed(4)
    inputs["delta"] = 60.0 * torch.randn(inputs["u"].shape, generator=gen)  # softplus(x) for |x| up to ~250
    inputs["A"] = -torch.logspace(-3, 2, 16).expand(32, 16).contiguous()  # dt |A| from ~0 to ~2.5e4
    inputs["z"] = 40.0 * torch.randn(inputs["u"].shape, generator=gen)
    return inputs


def test_lanes_extreme_arguments_stay_finite_and_match(kernel_calls):
    inputs = extreme_inputs()
    y, last = selective_scan_cpu(**inputs, delta_softplus=True, return_last_state=True)
    ref_y, ref_last = selective_scan_reference(**{k: v.double() if v is not None else None for k, v in inputs.items()},
                                               delta_softplus=True, return_last_state=True)
    assert lanes_ran(kernel_calls)
    assert torch.isfinite(y).all() and torch.isfinite(last).all()
    assert_matches(y.double(), ref_y, rel=1e-5, what="y")
    assert_matches(last.double(), ref_last, rel=1e-5, what="last_state")


def test_lanes_exp_is_accurate_per_step():
    # one step from h = 0 and then one from a known state isolates exp(dt A): y_1 = C (exp(dt A) h_0 + dt B u)
    dim, n = 16, 16
    A = -torch.linspace(0.01, 40.0, n).expand(dim, n).contiguous()
    delta = torch.linspace(0.001, 3.0, dim)[None, :, None].expand(1, dim, 2).contiguous()
    u = torch.ones(1, dim, 2)
    B = torch.zeros(1, 1, n, 2)
    B[..., 0] = 1.0  # h_0 = dt_0 * 1, nothing added at step 1
    C = torch.zeros(1, 1, n, 2)
    C[..., 1] = 1.0
    y = selective_scan_cpu(u, delta, A, B, C)
    expected = (delta[0, :, 0, None].double() * torch.exp(delta[0, :, 1, None].double() * A.double())).sum(-1)
    torch.testing.assert_close(y[0, :, 1].double(), expected, rtol=2e-7, atol=0)


def test_lanes_softplus_is_accurate_over_its_whole_range(kernel_calls):
    # one step with B = C = e_0 and u = 1 reads dt = softplus(delta) out of y, one channel per argument: the table
    # log1p near 0 and 1 of its argument, both tails, torch's threshold at 20 and the clamp of |x| at 100
    x = torch.cat([torch.linspace(-120.0, 120.0, 14336), torch.linspace(-1.0, 1.0, 1023), torch.zeros(1),
                   torch.linspace(19.0, 21.0, 1024)])
    dim = x.numel()
    B = torch.zeros(1, 1, 16, 1)
    B[0, 0, 0] = 1.0
    y = selective_scan_cpu(torch.ones(1, dim, 1), x[None, :, None].contiguous(), -torch.ones(dim, 16), B, B.clone(),
                           delta_softplus=True)[0, :, 0].double()
    assert lanes_ran(kernel_calls)
    expected = torch.nn.functional.softplus(x.double())
    relative = (y - expected).abs() / expected

    def worst(low, high):
        return relative[(x >= low) & (x < high)].max().item()

    # exp(x) as 2^(x log2 e) in float carries the rounding of x log2 e: a relative 6e-8 of |x| in the exponent
    assert worst(-20.0, 20.0) <= 5e-7
    assert worst(-87.0, -20.0) <= 2e-6
    assert torch.equal(y[x >= 20.0], x[x >= 20.0].double())  # the threshold: x itself, as torch's
    assert y[x < -88.0].abs().max().item() <= 1.2e-38  # below the float range: 0 (flushed) or the denormal
    assert y[x == 0.0].item() == pytest.approx(0.6931471805599453, rel=1e-7)


def streamed_and_cached():
    """The inputs, y of batch 2 (26 MB: written with non-temporal stores) and y of its first sample alone (13 MB:
    plain stores). Channels do not depend on the batch, so the two must agree bit for bit on sample 0."""
    inputs = make_inputs(batch=2, dim=512, length=6400, d_state=16, groups=4, seed=5)
    assert 4 * inputs["u"].numel() >= 24 << 20 > 2 * inputs["u"].numel()
    whole = selective_scan_cpu(**inputs, delta_softplus=True)
    first = selective_scan_cpu(**{k: v[:1] if k in ("u", "delta", "z", "B", "C") else v for k, v in inputs.items()},
                               delta_softplus=True)
    return inputs, whole, first


def test_an_output_beyond_the_caches_is_streamed_to_the_same_values(kernel_calls):
    inputs, whole, first = streamed_and_cached()
    assert kernel_calls.count(("forward_lanes_f32", 0)) == 2
    assert torch.equal(whole[:1], first)
    assert_matches(whole, scan_module.selective_scan_chunked(**inputs, delta_softplus=True), rel=2e-5, what="y")


_PROBE = """
import json, sys, torch
sys.path.insert(0, {tests!r})
from mvsmamba.ssm import cpu_kernel, selective_scan_reference
from test_selective_scan import make_inputs, run_with_grads
from mvsmamba.ssm.selective_scan import selective_scan_cpu
import importlib
module = importlib.import_module("mvsmamba.ssm.selective_scan")
assert cpu_kernel.load() is not None, cpu_kernel.unavailable_reason()
calls = []
original = module._kernel_status
module._kernel_status = lambda f, *a: calls.append((f, original(f, *a))) or calls[-1][1]
errors = {{}}
for length in (5, 64, 131):
    inputs = make_inputs(dim=32, length=length, d_state=16, groups=2)
    ref, ref_grads = run_with_grads(selective_scan_reference, inputs, delta_softplus=True)
    out, grads = run_with_grads(selective_scan_cpu, inputs, delta_softplus=True)
    for name, a, b in [("y", out[0], ref[0]), ("last", out[1], ref[1])] + [(k, grads[k], ref_grads[k]) for k in grads]:
        errors[f"{{name}}@{{length}}"] = ((a - b).abs().max() / b.abs().max()).item()
from mvsmamba.ssm import causal_conv1d
from test_causal_conv1d import grads_of, make, reference
for width in (2, 4, 5):  # the width-4 sweep and the tap-by-tap one
    x, weight, bias = make(length=70, width=width)
    as_double = [t.double() for t in (x, weight, bias)]
    upstream = torch.randn(x.shape)
    ref, ref_grads = grads_of(lambda *a: reference(*a, "silu"), *as_double, upstream.double())
    out, grads = grads_of(lambda *a: causal_conv1d(*a, activation="silu", backend="cpu"), x, weight, bias, upstream)
    pairs = [("conv", out, ref)] + [(f"conv-grad{{i}}", g, r) for i, (g, r) in enumerate(zip(grads, ref_grads))]
    for name, a, b in pairs:
        errors[f"{{name}}@{{width}}"] = ((a.double() - b).abs().max() / b.abs().max()).item()
from test_cpu_kernel_lanes import streamed_and_cached
_, whole, first = streamed_and_cached()
print(json.dumps({{"errors": errors, "lanes": ["forward_lanes_f32", 0] in [list(c) for c in calls],
                  "streamed_equal": torch.equal(whole[:1], first)}}))
"""


@pytest.mark.parametrize("flags, lanes", [("-mno-avx512f", True), ("-mno-avx512f -mno-avx2 -mno-fma", False)],
                         ids=["avx2", "plain"])
def test_other_instruction_sets_build_and_match(flags, lanes, tmp_path):
    # the AVX2 lanes and the plain C++ loops, built from the same sources with the instruction sets switched off (the
    # causal convolution's loops too)
    env = dict(os.environ, MVSMAMBA_KERNEL_FLAGS=flags, MVSMAMBA_KERNEL_CACHE=str(tmp_path))
    tests = os.path.dirname(__file__)
    done = subprocess.run([sys.executable, "-c", _PROBE.format(tests=tests)], env=env, capture_output=True,
                          text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-3000:]
    result = json.loads(done.stdout.strip().splitlines()[-1])
    assert result["lanes"] is lanes
    assert result["streamed_equal"]
    worst = max(result["errors"].values())
    assert worst <= 2e-5, result["errors"]


def test_the_kernel_leaves_the_threads_float_modes_as_it_found_them():
    # the lanes path switches flush-to-zero on inside its tasks; torch's own work on the same threads afterwards
    # must still produce denormals
    selective_scan_cpu(**make_inputs(dim=64, length=300, d_state=16, groups=2), delta_softplus=True)
    tiny = torch.full((1 << 22,), 1e-38) / 100.0  # large enough to run on every intra-op thread
    assert (tiny > 0).all()
