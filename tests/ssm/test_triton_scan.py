"""The Triton scan (backend "triton") against the sequential reference, forward and every gradient, on the CPU in
Triton's interpreter (no GPU here) and, marked gpu, compiled on CUDA tensors; its operators' fake implementations;
how "auto" chooses a backend."""
from __future__ import annotations

import functools
import logging
import os
import subprocess
import sys

import pytest
import torch
from helpers.scans import assert_matches, make_inputs, run_with_grads

from mvsmamba.ssm import selective_scan, selective_scan_reference, triton_kernel
from mvsmamba.ssm.scan_backends import selective_scan_chunked, selective_scan_triton

from mvsmamba.ssm import scan_backends as scan_module

needs_triton = pytest.mark.skipif(not triton_kernel.available(),
                                  reason=f"no triton: {triton_kernel.unavailable_reason()}")
# CPU tensors run the programs only in the interpreter (a process without CUDA)
interpreted = pytest.mark.skipif(not (triton_kernel.available() and triton_kernel.interpreted()),
                                 reason="the Triton programs are compiled for CUDA in this process")
needs_cuda = pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")


def assert_triton_matches_reference(inputs, *, delta_softplus=True, return_last_state=True, rel=2e-5, **tiling):
    ref_out, ref_grads = run_with_grads(selective_scan_reference, inputs, delta_softplus=delta_softplus,
                                        return_last_state=return_last_state)
    out, grads = run_with_grads(functools.partial(selective_scan_triton, **tiling), inputs,
                                delta_softplus=delta_softplus, return_last_state=return_last_state)
    for k, (actual, expected) in enumerate(zip(out, ref_out)):
        assert_matches(actual, expected, rel, what=("y", "last_state")[k])
    assert grads.keys() == ref_grads.keys()
    for name in grads:
        assert_matches(grads[name], ref_grads[name], rel, what=f"grad {name}")


@interpreted
@pytest.mark.parametrize("case", [
    # the network's shape: four scan directions as groups, N = 16, L = 16 x 24 tokens (whole chunks)
    dict(inputs=dict(batch=1, dim=16, length=384, d_state=16, groups=4)),
    # a partial last chunk (45 = 2 x 16 + 13), two groups
    dict(inputs=dict(dim=8, length=45, d_state=16, groups=2)),
    # N = 3 pads to 4 states; chunks of 8 steps, the last of 5
    dict(inputs=dict(dim=4, length=37, d_state=3), chunk_length=8),
    # B and C with different group counts; two rows a program: the rows are one group's channels in one chunk, so
    # the backward sums B's and C's gradients before its atomic adds
    dict(inputs=dict(batch=1, dim=4, length=12, groups=2, c_groups=4), chunk_length=8, rows=2),
    # one step
    dict(inputs=dict(dim=4, length=1), chunk_length=4),
], ids=["network-L384-G4-N16", "L45-partial-chunk-G2", "N3-T8", "BC-groups-rows2", "L1"])
def test_triton_matches_the_reference_with_every_option(case):
    tiling = {k: v for k, v in case.items() if k != "inputs"}
    assert_triton_matches_reference(make_inputs(**case["inputs"]), **tiling)


@interpreted
def test_triton_without_the_options_and_without_softplus():
    inputs = make_inputs(dim=4, length=30, use_z=False, use_D=False, use_bias=False)
    assert_triton_matches_reference(inputs, delta_softplus=False, return_last_state=False, chunk_length=8)


@interpreted
def test_triton_float64_is_exact_to_rounding():
    inputs = make_inputs(dim=4, length=21, groups=2, dtype=torch.float64)
    assert_triton_matches_reference(inputs, rel=1e-12, chunk_length=4)


@interpreted
def test_gradient_through_the_last_state_only():
    inputs = {k: v.requires_grad_() for k, v in make_inputs(dim=4, length=19).items() if v is not None}
    for scan in (selective_scan_reference, functools.partial(selective_scan_triton, chunk_length=8)):
        _, last = scan(**inputs, delta_softplus=True, return_last_state=True)
        grads = torch.autograd.grad(last.square().sum(), list(inputs.values()), allow_unused=True)
        if scan is selective_scan_reference:
            expected = grads
    for name, actual, wanted in zip(inputs, grads, expected):
        if wanted is None:  # z and D do not reach the state
            assert actual is None or not actual.any(), name
        else:
            assert_matches(actual, wanted, 2e-5, what=name)


@interpreted
def test_bfloat16_in_float32_arithmetic_out_in_bfloat16():
    inputs = {k: v.to(torch.bfloat16) for k, v in make_inputs(dim=4, length=12).items()}
    y = selective_scan_triton(**inputs, delta_softplus=True, chunk_length=4)
    assert y.dtype == torch.bfloat16
    expected = selective_scan_reference(**{k: v.float() for k, v in inputs.items()}, delta_softplus=True)
    torch.testing.assert_close(y.float(), expected, rtol=0.02, atol=0.02)


@interpreted
def test_the_operators_have_fake_implementations_and_compile_in_one_graph():
    from mvsmamba.ssm.triton_kernel import ops

    inputs = make_inputs(batch=1, dim=2, length=6, d_state=2, groups=2)
    args = [inputs[k] for k in ("u", "delta", "A")] + [inputs[k].contiguous() for k in ("B", "C")]
    args += [inputs[k] for k in ("D", "z", "delta_bias")]
    with torch._subclasses.fake_tensor.FakeTensorMode() as mode:
        fake = [mode.from_tensor(t) for t in args]
        y, last, starts, dsum = ops.scan_forward(*fake, True, 4, 0)
    assert (y.shape, last.shape, starts.shape, dsum.shape) == ((1, 2, 6), (1, 2, 2), (1, 2, 2, 2), (1, 2, 2))

    def scan(u):
        return selective_scan(u, *[inputs[k] for k in ("delta", "A", "B", "C", "D", "z", "delta_bias")],
                              delta_softplus=True, backend="triton")

    eager = scan(inputs["u"])  # the first scan loads the programs (an import torch.compile does not trace)
    compiled = torch.compile(scan, backend="aot_eager", fullgraph=True)
    torch.testing.assert_close(compiled(inputs["u"]), eager, rtol=0, atol=0)


@interpreted
def test_a_wrong_call_names_the_operator():
    from mvsmamba.ssm.triton_kernel import ops

    inputs = make_inputs(dim=4, length=8, groups=2)
    args = [inputs[k].contiguous() for k in ("u", "delta", "A", "B", "C")] + [None, None, None]
    with pytest.raises(ValueError, match="mvsmamba::triton_scan_forward: chunk must be a power of two, got 6"):
        ops.scan_forward(*args, False, 6, 0)
    args[1] = args[1].double()
    with pytest.raises(ValueError, match="mvsmamba::triton_scan_forward: delta must be torch.float32 like u"):
        ops.scan_forward(*args, False, 4, 0)


@needs_triton
def test_compiled_programs_refuse_cpu_tensors(monkeypatch):
    monkeypatch.setattr(triton_kernel, "interpreted", lambda: False)
    with pytest.raises(ValueError, match="compiled Triton programs need CUDA tensors.*TRITON_INTERPRET=1"):
        selective_scan(**make_inputs(length=5), backend="triton")


# ------------------------------------------------------------------------------------------------ choosing a backend

@pytest.mark.parametrize("mamba_ssm, triton_compiled, expected", [
    (True, True, "cuda"), (False, True, "triton"), (False, False, "chunked"),
], ids=["mamba-ssm", "triton", "neither"])
def test_auto_on_cuda_takes_mamba_ssm_else_triton_else_chunked(monkeypatch, mamba_ssm, triton_compiled, expected):
    monkeypatch.setattr(scan_module._external, "cuda_selective_scan", lambda: (lambda *a: None) if mamba_ssm else None)
    monkeypatch.setattr(triton_kernel, "available", lambda: triton_compiled)
    monkeypatch.setattr(triton_kernel, "interpreted", lambda: not triton_compiled)
    assert scan_module._auto_choice("cuda", torch.float32) == expected
    # mamba-ssm has no float64 kernel
    assert scan_module._auto_choice("cuda", torch.float64) == ("triton" if triton_compiled else "chunked")


def test_the_environment_variable_forces_the_backend_of_auto_and_is_recorded(monkeypatch, caplog):
    inputs = make_inputs(dim=4, length=30)
    monkeypatch.setenv("MVSMAMBA_SCAN_BACKEND", "chunked")
    monkeypatch.setattr(scan_module, "_LOGGED_CHOICES", set())
    with caplog.at_level(logging.INFO, logger="mvsmamba.ssm.scan_backends"):
        first = selective_scan(**inputs)
        selective_scan(**inputs)
    torch.testing.assert_close(first, selective_scan_chunked(**inputs), rtol=0, atol=0)
    said = [r.getMessage() for r in caplog.records if "backend 'auto' takes" in r.getMessage()]
    assert said == ["selective scan: backend 'auto' takes 'chunked' for cpu tensors: MVSMAMBA_SCAN_BACKEND asks for it"]
    assert scan_module.auto_backend_choices()["forced"] == "chunked"
    monkeypatch.setenv("MVSMAMBA_SCAN_BACKEND", "fast")
    with pytest.raises(ValueError, match="MVSMAMBA_SCAN_BACKEND='fast' is no scan backend; valid backends are "
                                         "reference, chunked, cpu, triton, cuda"):
        selective_scan(**inputs)


def test_the_run_record_names_the_backend_auto_takes(monkeypatch):
    from mvsmamba.runs.record import environment

    monkeypatch.setenv("MVSMAMBA_SCAN_BACKEND", "chunked")
    expected_cuda = "chunked" if torch.cuda.is_available() else None
    assert environment()["scan_backend"] == {"cpu": "chunked", "cuda": expected_cuda, "forced": "chunked"}


def test_auto_choices_name_the_cpu_backend(monkeypatch):
    monkeypatch.delenv("MVSMAMBA_SCAN_BACKEND", raising=False)
    choices = scan_module.auto_backend_choices()
    assert choices["cpu"] == "cpu" and choices["forced"] is None
    assert (choices["cuda"] is None) == (not torch.cuda.is_available())


# ------------------------------------------------------------------------------------------------ longer, and on a GPU

@pytest.mark.slow
@interpreted
@pytest.mark.parametrize("options", [dict(groups=4, c_groups=None), dict(use_D=False), dict(use_z=False)],
                         ids=["grouped-B-only", "no-D", "no-z"])
@pytest.mark.parametrize("delta_softplus", [False, True])
def test_triton_across_options_slow(options, delta_softplus):
    assert_triton_matches_reference(make_inputs(dim=8, length=45, **options), delta_softplus=delta_softplus,
                                    chunk_length=8)


@pytest.mark.slow
@interpreted
def test_triton_on_a_long_sequence_slow():
    inputs = make_inputs(batch=1, dim=3, length=3000, d_state=4, delta_scale=0.05, a_scale=0.5)
    assert_triton_matches_reference(inputs)


@pytest.mark.slow
@interpreted
def test_opcheck_the_operators_slow():
    from mvsmamba.ssm.triton_kernel import ops

    inputs = make_inputs(batch=1, dim=2, length=6, d_state=2, groups=2)
    args = [inputs[k].contiguous() for k in ("u", "delta", "A", "B", "C", "D", "z", "delta_bias")]
    torch.library.opcheck(ops.scan_forward, (*[a.clone().requires_grad_() for a in args], True, 4, 0))
    y, last, starts, dsum = ops.scan_forward(*args, True, 4, 0)
    torch.library.opcheck(ops.scan_backward, (*args, starts, dsum, torch.randn_like(y), torch.randn_like(last), True,
                                              4, 0))


@pytest.mark.slow
@needs_triton
def test_every_program_compiles_for_an_h100_without_spills():
    # no GPU needed: Triton compiles for the architecture and its bundled ptxas reports registers and spills
    env = {k: v for k, v in os.environ.items() if k != "TRITON_INTERPRET"}
    done = subprocess.run([sys.executable, "-m", "mvsmamba.tools.compile_triton", "--arch", "90"], capture_output=True,
                          text=True, env=env, timeout=600)
    assert done.returncode == 0, done.stderr
    lines = done.stdout.splitlines()
    assert len(lines) == 22 and all("0 bytes spill stores" in line for line in lines), done.stdout


@pytest.mark.gpu
@needs_cuda
@needs_triton
@pytest.mark.parametrize("case", [dict(batch=2, dim=64, length=1000, d_state=16, groups=4),
                                  dict(batch=2, dim=16, length=45, d_state=3),
                                  dict(batch=1, dim=8, length=300, d_state=16, dtype=torch.float64)],
                         ids=["network-like", "partial-chunk-N3", "float64"])
def test_triton_on_cuda_matches_the_reference(case):
    inputs = {k: None if v is None else v.cuda() for k, v in make_inputs(**case).items()}
    rel = 1e-10 if case.get("dtype") == torch.float64 else 1e-4
    assert_triton_matches_reference(inputs, rel=rel)
