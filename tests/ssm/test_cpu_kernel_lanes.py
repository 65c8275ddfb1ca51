"""The C++ kernel's float32 forward with channels in the vector lanes (16 channels per AVX-512 register, 8 per AVX2
one), held to the sequential reference: ragged tiles and chunks, every option, extreme arguments.

Every test holds on whichever path the loaded build takes (:func:`cpu_kernel.lanes_width`: 16, 8, or 0 for a build
without a vector path, where the same calls run the per-channel loops); ``test_instruction_sets.py`` runs this module
again against the AVX2 and plain builds of the same sources."""
from __future__ import annotations

import os

import pytest
import torch
from helpers.scans import assert_matches, compare_backends, make_inputs

from mvsmamba.ssm import cpu_kernel, selective_scan_reference
from mvsmamba.ssm.scan_backends import selective_scan_cpu

from mvsmamba.ssm import scan_backends as scan_module
pytestmark = pytest.mark.skipif(cpu_kernel.load() is None, reason=f"no cpu kernel: {cpu_kernel.unavailable_reason()}")
#: channels per vector of this build's lanes path (0: none)
WIDTH = cpu_kernel.lanes_width()


def test_the_build_is_the_one_asked_for():
    # the nested runs of test_kernel_builds.py say which build they asked for
    expected = os.environ.get("MVSMAMBA_EXPECT_LANES_WIDTH")
    assert WIDTH == (int(expected) if expected is not None else WIDTH)
    assert WIDTH in (0, 8, 16)


def lanes_ran(calls) -> bool:
    """Whether the lanes path computed a forward, which it must wherever the build has one."""
    ran = ("scan_forward_lanes_f32", 0) in calls
    return ran if WIDTH else not ran and ("scan_forward_f32", 0) in calls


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
    # half a vector of channels per group (8 on AVX-512, 4 on AVX2): the per-channel path, with the same results
    per_group = WIDTH // 2 or 8
    inputs = make_inputs(dim=3 * per_group, length=40, d_state=16, groups=3)
    compare_backends(inputs, backend="cpu")
    assert ("scan_forward_f32", 0) in kernel_calls
    assert ("scan_forward_lanes_f32", 0) not in kernel_calls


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


#: per build: worst relative error of softplus on [-20, 20] and on the lower tail, where the tail ends, and the
#: largest value below the float range. AVX-512 takes log1p from a 32-point table and x log2 e by one FMA; AVX2
#: keeps the atanh series, rounds x log2 e before the exp2 (a relative 6e-8 of |x| in the exponent) and returns 0
#: below 2^-125; the per-channel loops use the scalar softplus, whose exp clamps its argument at -87.
SOFTPLUS_BOUNDS = {16: (5e-7, 2e-6, -87.0, 1.2e-38), 8: (1.2e-6, 6e-6, -125.0 / 1.4426950408889634, 0.0),
                   0: (5e-7, 5e-7, -87.0, 1.7e-38)}


def test_softplus_is_accurate_over_its_whole_range(kernel_calls):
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

    central, tail, tail_end, below_range = SOFTPLUS_BOUNDS[WIDTH]
    assert worst(-20.0, 20.0) <= central
    assert worst(tail_end, -20.0) <= tail
    assert torch.equal(y[x >= 20.0], x[x >= 20.0].double())  # the threshold: x itself, as torch's
    assert y[x < -88.0].abs().max().item() <= below_range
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
    assert kernel_calls.count(("scan_forward_lanes_f32", 0) if WIDTH else ("scan_forward_f32", 0)) == 2
    assert torch.equal(whole[:1], first)
    assert_matches(whole, scan_module.selective_scan_chunked(**inputs, delta_softplus=True), rel=2e-5, what="y")


def test_the_kernel_leaves_the_threads_float_modes_as_it_found_them():
    # the lanes path switches flush-to-zero on inside its tasks; torch's own work on the same threads afterwards
    # must still produce denormals
    selective_scan_cpu(**make_inputs(dim=64, length=300, d_state=16, groups=2), delta_softplus=True)
    tiny = torch.full((1 << 22,), 1e-38) / 100.0  # large enough to run on every intra-op thread
    assert (tiny > 0).all()
