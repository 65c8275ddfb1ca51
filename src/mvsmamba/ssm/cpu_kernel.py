"""Optional fused C++ kernels for CPU tensors, built on first use into one library: the selective scan
(``csrc/selective_scan_cpu.cpp``) and the causal depth-wise convolution (``csrc/causal_conv1d_cpu.cpp``).

The sources have a plain C interface (no torch headers), so ``g++`` compiles them in a few seconds; the shared library
is cached under ``$MVSMAMBA_KERNEL_CACHE`` (default ``~/.cache/mvsmamba/kernels``), keyed by the sources, the flags
and the CPU, and loaded with ctypes. Without a compiler, or with ``MVSMAMBA_CPU_KERNEL=0``, :func:`load` returns None
and the caller falls back to the pure-PyTorch backend. ``python -m mvsmamba.ssm.cpu_kernel`` builds it ahead of time.
``MVSMAMBA_KERNEL_FLAGS`` adds compiler flags (part of the cache key), e.g. ``-mno-avx512f`` to build the AVX2 paths
on an AVX-512 machine, as the tests do.
"""
from __future__ import annotations

import ctypes
import functools
import hashlib
import os
import platform
import shutil
import subprocess
import tempfile
from pathlib import Path
from typing import Optional

import torch

__all__ = ["SOURCES", "build", "call", "load", "pointer", "unavailable_reason"]

_CSRC = Path(__file__).with_name("csrc")
SOURCES = tuple(sorted(_CSRC.glob("*.cpp")))
# No fast-math flag: it would change the process's float environment on load. -fopenmp-simd honours the `omp simd`
# loop pragmas (reductions over the state vector); -fopenmp adds the thread pool, and the build retries without it
# (std::thread) where libgomp is missing.
_FLAGS = ["-O3", "-march=native", "-fno-math-errno", "-fno-trapping-math", "-fopenmp-simd", "-fPIC", "-shared",
          "-std=c++17", "-pthread"]
_THREAD_FLAGS = (["-fopenmp"], [])
_FUNCTIONS = ("mvsmamba_scan_forward_f32", "mvsmamba_scan_forward_f64", "mvsmamba_scan_forward_lanes_f32",
              "mvsmamba_scan_backward_f32", "mvsmamba_scan_backward_f64",
              "mvsmamba_causal_conv1d_forward_f32", "mvsmamba_causal_conv1d_forward_f64",
              "mvsmamba_causal_conv1d_backward_f32", "mvsmamba_causal_conv1d_backward_f64")


def _cpu_identity() -> str:
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as info:
            return next((line for line in info if line.startswith("flags")), platform.processor())
    except OSError:
        return platform.processor()


def _flags() -> list[str]:
    return [*_FLAGS, *os.environ.get("MVSMAMBA_KERNEL_FLAGS", "").split()]


def _library_path(compiler: str) -> Path:
    key = hashlib.sha256()
    headers = sorted(_CSRC.glob("*.h"))  # part of every source that includes them
    for part in (*(path.read_bytes() for path in (*SOURCES, *headers)),
                 " ".join([compiler, *_flags(), str(_THREAD_FLAGS)]).encode(), platform.machine().encode(),
                 _cpu_identity().encode()):
        key.update(part)
    root = Path(os.environ.get("MVSMAMBA_KERNEL_CACHE", Path.home() / ".cache" / "mvsmamba" / "kernels"))
    return root / f"mvsmamba_cpu-{key.hexdigest()[:16]}.so"


def build() -> Path:
    """Compile the kernel into the cache (no-op when it is there) and return the library's path."""
    compiler = os.environ.get("CXX") or shutil.which("g++") or shutil.which("c++")
    if compiler is None:
        raise RuntimeError("no C++ compiler (g++ or $CXX) on PATH")
    target = _library_path(compiler)
    if target.exists():
        return target
    try:
        target.parent.mkdir(parents=True, exist_ok=True)
    except OSError:  # a read-only home: the temporary directory will do
        target = Path(tempfile.gettempdir()) / "mvsmamba-kernels" / target.name
        if target.exists():
            return target
        target.parent.mkdir(parents=True, exist_ok=True)
    # build next to the target, then rename: concurrent processes never load a half-written library
    with tempfile.TemporaryDirectory(dir=target.parent) as scratch:
        partial = Path(scratch) / target.name
        for threading in _THREAD_FLAGS:
            result = subprocess.run([compiler, *_flags(), *threading, *map(str, SOURCES), "-o", str(partial)],
                                    capture_output=True, text=True)
            if result.returncode == 0:
                os.replace(partial, target)
                return target
        raise RuntimeError(f"compiling {', '.join(p.name for p in SOURCES)} failed:\n{result.stderr[-2000:]}")


@functools.lru_cache(maxsize=None)
def _load() -> tuple[Optional[ctypes.CDLL], Optional[str]]:
    if os.environ.get("MVSMAMBA_CPU_KERNEL", "1") == "0":
        return None, "disabled by MVSMAMBA_CPU_KERNEL=0"
    try:
        library = ctypes.CDLL(str(build()))
    except Exception as error:  # noqa: BLE001 - any failure means: use the PyTorch backend
        return None, f"{type(error).__name__}: {error}"
    for name in _FUNCTIONS:
        getattr(library, name).restype = ctypes.c_int
    return library, None


def load() -> Optional[ctypes.CDLL]:
    """The loaded kernel library, or None when it cannot be built or is disabled (see :func:`unavailable_reason`)."""
    return _load()[0]


def unavailable_reason() -> Optional[str]:
    """Why :func:`load` returns None, or None when the kernel is there."""
    return _load()[1]


def pointer(tensor: Optional[torch.Tensor]) -> ctypes.c_void_p:
    """Raw data pointer of a contiguous CPU tensor (NULL for None), for the kernel's C interface."""
    return ctypes.c_void_p(None if tensor is None else tensor.data_ptr())


def call(function: str, *args) -> int:
    """Call the loaded library's ``function`` and return its status (0: done). Tensors and None become pointers, bools
    C ints, ints int64; torch's thread count is appended, as every kernel function takes it last."""
    converted = [ctypes.c_int(a) if isinstance(a, bool)
                 else pointer(a) if a is None or isinstance(a, torch.Tensor) else ctypes.c_int64(a)
                 for a in args]
    return getattr(load(), function)(*converted, ctypes.c_int(torch.get_num_threads()))


if __name__ == "__main__":
    print(build() if load() is not None else f"CPU scan kernel unavailable: {unavailable_reason()}")
