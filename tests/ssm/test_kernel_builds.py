"""How the C++ CPU kernel is built, cached, verified and loaded, and that every instruction-set path it can take
passes the kernel tests: the AVX2 and plain-C++ builds of the same sources run the kernel test modules on this
machine, and the tests that run scans through the network run with the kernel switched off (the pure-PyTorch
fallback)."""
from __future__ import annotations

import os
import shutil
import subprocess
import sys
import warnings
from pathlib import Path

import pytest

from mvsmamba.ssm import cpu_kernel

ROOT = Path(__file__).resolve().parents[2]
#: set in the nested test runs, which must not start nested runs of their own
NESTED = "MVSMAMBA_NESTED_KERNEL_RUN"
nested_run = pytest.mark.skipif(os.environ.get(NESTED) == "1", reason="inside a nested kernel test run")
needs_compiler = pytest.mark.skipif(shutil.which("g++") is None and not os.environ.get("CXX"), reason="no compiler")


def python(code_or_args: str | list[str], env: dict[str, str], timeout: float = 600) -> subprocess.CompletedProcess:
    args = ["-c", code_or_args] if isinstance(code_or_args, str) else code_or_args
    return subprocess.run([sys.executable, *args], cwd=ROOT, env=env, capture_output=True, text=True,
                          timeout=timeout)


def clean_env(tmp_path: Path, **extra: str) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if not k.startswith("MVSMAMBA_")}
    return {**env, "MVSMAMBA_KERNEL_CACHE": str(tmp_path / "cache"), "PYTHONPATH": str(ROOT / "src"), **extra}


#: (build, compiler flags, lanes width it must have)
BUILDS = [("avx2", "-mno-avx512f", 8), ("plain", "-mno-avx512f -mno-avx2 -mno-fma", 0)]
#: the modules that test the kernels, each against the sequential reference
KERNEL_TESTS = ["tests/ssm/test_cpu_kernel_lanes.py", "tests/ssm/test_selective_scan.py",
                "tests/ssm/test_causal_conv1d.py"]
#: the tests that run the scan and the convolution through the Mamba blocks and the network
NETWORK_TESTS = ["tests/ssm/test_mamba.py", "tests/ssm/test_selective_scan.py", "tests/ssm/test_causal_conv1d.py",
                 "tests/models/test_network.py", "tests/models/test_scans.py"]


@nested_run
@needs_compiler
@pytest.mark.parametrize("build, flags, width", BUILDS, ids=[b[0] for b in BUILDS])
def test_every_instruction_set_passes_the_kernel_tests(build, flags, width, tmp_path):
    if width and width == cpu_kernel.lanes_width():
        pytest.skip(f"the native build is the {build} one; the suite's own run covers it")
    if width == 8 and "avx2" not in Path("/proc/cpuinfo").read_text():
        pytest.skip("this CPU has no AVX2")
    env = clean_env(tmp_path, MVSMAMBA_KERNEL_FLAGS=flags, MVSMAMBA_EXPECT_LANES_WIDTH=str(width), **{NESTED: "1"})
    done = python(["-m", "pytest", "-q", "-rs", "-p", "no:cacheprovider", *KERNEL_TESTS], env)
    assert done.returncode == 0, done.stdout[-4000:]
    assert " passed" in done.stdout and "no cpu kernel" not in done.stdout, done.stdout[-2000:]


@nested_run
def test_the_network_runs_its_tests_without_the_kernel(tmp_path):
    # the pure-PyTorch fallback: every scan and convolution of the network's tests goes through it
    env = clean_env(tmp_path, MVSMAMBA_CPU_KERNEL="0", **{NESTED: "1"})
    done = python(["-m", "pytest", "-q", "-p", "no:cacheprovider", *NETWORK_TESTS], env)
    assert done.returncode == 0, done.stdout[-4000:]
    assert not (tmp_path / "cache").exists()  # nothing was built


def test_the_cache_follows_the_environment(monkeypatch, tmp_path):
    monkeypatch.delenv("MVSMAMBA_KERNEL_CACHE", raising=False)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert cpu_kernel.cache_dir() == tmp_path / "xdg" / "mvsmamba" / "kernels"
    monkeypatch.delenv("XDG_CACHE_HOME")
    assert cpu_kernel.cache_dir() == Path.home() / ".cache" / "mvsmamba" / "kernels"
    monkeypatch.setenv("MVSMAMBA_KERNEL_CACHE", str(tmp_path / "mine"))
    assert cpu_kernel.cache_dir() == tmp_path / "mine"
    assert cpu_kernel.library_path().parent == tmp_path / "mine"


LOAD = "from mvsmamba.ssm import cpu_kernel; print(cpu_kernel.load() is not None, cpu_kernel.unavailable_reason())"


@pytest.fixture
def cached(tmp_path):
    """A cache folder holding this process's verified build (library and record), as a prebuild leaves it."""
    built = cpu_kernel.build()
    folder = tmp_path / "cache"
    folder.mkdir()
    for path in (built, built.with_suffix(".json")):
        shutil.copy2(path, folder / path.name)
    return folder / built.name


@needs_compiler
def test_a_damaged_cached_kernel_is_rebuilt_never_loaded(cached, tmp_path):
    os.truncate(cached, 20000)  # what killed every later run with SIGBUS
    done = python(LOAD, clean_env(tmp_path))
    assert done.returncode == 0, done.stderr[-2000:]
    assert done.stdout.split()[0] == "True", done.stdout + done.stderr
    assert cpu_kernel.verify(cached) is None and "Warning" not in done.stderr


@pytest.mark.parametrize("damage", ["truncated", "empty", "no-record", "other-bytes", "absent"])
def test_a_library_that_does_not_match_its_record_never_verifies(damage, cached):
    good = cached.read_bytes()
    assert cpu_kernel.verify(cached) is None
    if damage == "truncated":
        os.truncate(cached, 20000)
    elif damage == "empty":
        cached.write_bytes(b"")
    elif damage == "no-record":
        cached.with_suffix(".json").unlink()
    elif damage == "other-bytes":
        cached.write_bytes(good[:-1] + bytes([good[-1] ^ 1]))  # same size, other bytes
    else:
        cached.unlink()
    assert cpu_kernel.verify(cached) is not None


def test_a_prebuilt_kernel_loads_without_a_compiler(cached, tmp_path):
    done = python(LOAD, {**clean_env(tmp_path), "PATH": str(tmp_path / "empty-bin")})
    assert done.stdout.split()[0] == "True", done.stdout + done.stderr
    assert "Warning" not in done.stderr


def test_without_a_compiler_or_kernel_the_fallback_is_warned_about_once(tmp_path):
    env = {**clean_env(tmp_path), "PATH": str(tmp_path / "empty-bin")}
    env.pop("CXX", None)
    code = ("import torch; from mvsmamba.ssm import selective_scan, causal_conv1d;"
            "u = torch.randn(1, 16, 20); A = -torch.ones(16, 4); B = torch.randn(1, 4, 20);"
            "selective_scan(u, u.abs(), A, B, B); selective_scan(u, u.abs(), A, B, B);"
            "causal_conv1d(u, torch.randn(16, 4), activation='silu'); print('ran')")
    done = python(code, env)
    assert done.returncode == 0 and done.stdout.strip() == "ran", done.stderr
    assert done.stderr.count("KernelUnavailableWarning") == 1, done.stderr
    assert "no C++ compiler" in done.stderr and "install g++" in done.stderr
    quiet = python(code, {**env, "MVSMAMBA_CPU_KERNEL": "0"})
    assert quiet.returncode == 0 and "Warning" not in quiet.stderr, quiet.stderr


def test_a_failed_load_warns_once_per_process(monkeypatch):
    def broken(force=False):
        raise RuntimeError("compiling selective_scan_cpu.cpp failed")

    monkeypatch.setattr(cpu_kernel, "build", broken)
    monkeypatch.delenv("MVSMAMBA_CPU_KERNEL", raising=False)
    cpu_kernel._load.cache_clear()
    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            assert cpu_kernel.load() is None and cpu_kernel.load() is None
            assert "compiling" in cpu_kernel.unavailable_reason()
        assert [w.category for w in caught] == [cpu_kernel.KernelUnavailableWarning]
        assert "MVSMAMBA_KERNEL_FLAGS" in str(caught[0].message)
    finally:
        monkeypatch.undo()
        cpu_kernel._load.cache_clear()


@needs_compiler
def test_a_read_only_cache_falls_back_to_the_temporary_folder(tmp_path):
    if os.geteuid() == 0:
        pytest.skip("root writes into read-only folders")
    (tmp_path / "cache").mkdir()
    (tmp_path / "cache").chmod(0o500)
    done = python(LOAD, {**clean_env(tmp_path), "TMPDIR": str(tmp_path)})
    assert done.stdout.split()[0] == "True", done.stderr


def test_the_command_line_helps_without_building_and_runs_without_warnings(tmp_path):
    env = clean_env(tmp_path)
    helped = python(["-W", "error", "-m", "mvsmamba.tools.build_cpu_kernel", "--help"], env)
    assert helped.returncode == 0 and "usage: mvsmamba-build-cpu-kernel" in helped.stdout
    assert not (tmp_path / "cache").exists()
    where = python(["-W", "error", "-m", "mvsmamba.tools.build_cpu_kernel", "--where"], env)
    assert where.returncode == 0 and where.stderr == "", where.stderr
    assert Path(where.stdout.strip()).parent == tmp_path / "cache"
