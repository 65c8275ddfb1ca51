"""Fixtures of the kernel tests."""
import pytest

from mvsmamba.ssm import cpu_kernel


@pytest.fixture
def kernel_calls(monkeypatch):
    """The C++ kernel functions called, as (name without "mvsmamba_", status), e.g. ("scan_forward_lanes_f32", 0)."""
    calls = []
    original = cpu_kernel.call

    def spy(function, *args):
        status = original(function, *args)
        calls.append((function.removeprefix("mvsmamba_"), status))
        return status

    monkeypatch.setattr(cpu_kernel, "call", spy)
    return calls
