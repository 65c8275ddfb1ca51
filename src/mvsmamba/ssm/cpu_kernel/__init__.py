"""Optional fused C++ kernels for CPU tensors, built on first use into one library: the selective scan
(``csrc/selective_scan_cpu.cpp``) and the causal depth-wise convolution (``csrc/causal_conv1d_cpu.cpp``).

The sources have a plain C interface (no torch headers), so ``g++`` compiles them in a few seconds. The library is
cached in :func:`cache_dir` under a name keyed by the sources, the flags and the CPU (not by where the compiler is:
a library built ahead with ``mvsmamba-build-cpu-kernel`` loads on a machine without one). Beside it, a
record of its size and SHA-256 written at build time: a library whose bytes do not match its record is never loaded
(a truncated file would kill the process with SIGBUS) but rebuilt. Without a usable kernel the callers fall back to
pure PyTorch, several times slower; that is warned about once per process (:class:`KernelUnavailableWarning`),
unless ``MVSMAMBA_CPU_KERNEL=0`` asked for it. ``MVSMAMBA_KERNEL_FLAGS`` adds compiler flags (part of the key), e.g.
``-mno-avx512f`` builds the AVX2 paths on an AVX-512 machine, as the tests do.
"""
from __future__ import annotations

import ctypes
import functools
import hashlib
import json
import os
import platform
import shutil
import subprocess
import tempfile
import warnings
from contextlib import contextmanager
from pathlib import Path
from typing import Iterator, Optional

import torch

try:
    import fcntl
except ImportError:  # Windows: builds are not serialised between processes
    fcntl = None

__all__ = ["KernelUnavailableWarning", "SOURCES", "available", "build", "cache_dir", "call", "lanes_width", "library_path",
           "load", "pointer", "unavailable_reason", "verify"]

_CSRC = Path(__file__).resolve().parent.parent / "csrc"
SOURCES = tuple(sorted(_CSRC.glob("*.cpp")))
_HEADERS = tuple(sorted(_CSRC.glob("*.h")))
# No fast-math flag: it would change the process's float environment on load. -fopenmp-simd honours the `omp simd`
# loop pragmas (reductions over the state vector); -fopenmp adds the thread pool, and the build retries without it
# (std::thread) where libgomp is missing.
_FLAGS = ["-O3", "-march=native", "-fno-math-errno", "-fno-trapping-math", "-fopenmp-simd", "-fPIC", "-shared",
          "-std=c++17", "-pthread"]
_THREAD_FLAGS = (["-fopenmp"], [])
_FUNCTIONS = ("mvsmamba_scan_forward_f32", "mvsmamba_scan_forward_f64", "mvsmamba_scan_forward_lanes_f32",
              "mvsmamba_scan_backward_f32", "mvsmamba_scan_backward_f64",
              "mvsmamba_causal_conv1d_forward_f32", "mvsmamba_causal_conv1d_forward_f64",
              "mvsmamba_causal_conv1d_backward_f32", "mvsmamba_causal_conv1d_backward_f64", "mvsmamba_lanes_width")
#: what a build record holds besides the library's size and hash
_RECORD_VERSION = 1


class KernelUnavailableWarning(RuntimeWarning):
    """The C++ CPU kernel could not be built or loaded: the pure-PyTorch backends run instead."""


def cache_dir() -> Path:
    """``$MVSMAMBA_KERNEL_CACHE``, else ``$XDG_CACHE_HOME/mvsmamba/kernels``, else ``~/.cache/mvsmamba/kernels``."""
    explicit = os.environ.get("MVSMAMBA_KERNEL_CACHE")
    if explicit:
        return Path(explicit)
    base = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
    return Path(base) / "mvsmamba" / "kernels"


def _cpu_identity() -> str:
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as info:
            return next((line for line in info if line.startswith("flags")), platform.processor())
    except OSError:
        return platform.processor()


def _flags() -> list[str]:
    return [*_FLAGS, *os.environ.get("MVSMAMBA_KERNEL_FLAGS", "").split()]


def _key() -> str:
    """What the library's bytes depend on: sources, headers, flags, an explicitly chosen compiler, the CPU."""
    key = hashlib.sha256()
    for part in (*(path.read_bytes() for path in (*SOURCES, *_HEADERS)),
                 " ".join([os.environ.get("CXX", ""), *_flags(), str(_THREAD_FLAGS)]).encode(),
                 platform.machine().encode(), _cpu_identity().encode()):
        key.update(part)
    return key.hexdigest()[:16]


def library_path(folder: Optional[Path] = None) -> Path:
    """Where the library for this machine, these sources and flags lives (in :func:`cache_dir` by default)."""
    return (folder or cache_dir()) / f"mvsmamba_cpu-{_key()}.so"


def _record_path(library: Path) -> Path:
    return library.with_suffix(".json")


def _sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def verify(library: Path) -> Optional[str]:
    """None when ``library`` and its build record agree (size and SHA-256), else what is wrong with it."""
    if not library.is_file():
        return f"{library} does not exist"
    try:
        record = json.loads(_record_path(library).read_text())
        size, digest = int(record["size"]), str(record["sha256"])
    except (OSError, ValueError, KeyError, TypeError):
        return f"{library} has no readable build record {_record_path(library).name}"
    actual = library.stat().st_size
    if actual != size:
        return f"{library} is {actual} bytes, its build record says {size} (damaged)"
    if _sha256(library) != digest:
        return f"{library} does not match the SHA-256 of its build record (damaged)"
    return None


@contextmanager
def _build_lock(library: Path) -> Iterator[None]:
    with open(library.with_suffix(".lock"), "w") as handle:
        if fcntl is not None:
            fcntl.flock(handle, fcntl.LOCK_EX)
        yield


def _compiler() -> str:
    compiler = os.environ.get("CXX") or shutil.which("g++") or shutil.which("c++")
    if compiler is None:
        raise RuntimeError("no C++ compiler (g++, c++ or $CXX) on PATH")
    return compiler


def _compile(target: Path) -> None:
    """Compile into a scratch folder beside ``target``, then rename library and record into place."""
    compiler = _compiler()
    with tempfile.TemporaryDirectory(dir=target.parent) as scratch:
        partial = Path(scratch) / target.name
        for threading in _THREAD_FLAGS:
            result = subprocess.run([compiler, *_flags(), *threading, *map(str, SOURCES), "-o", str(partial)],
                                    capture_output=True, text=True)
            if result.returncode == 0:
                break
        else:
            raise RuntimeError(f"compiling {', '.join(p.name for p in SOURCES)} with {compiler} failed:\n"
                               f"{result.stderr[-2000:]}")
        record = Path(scratch) / _record_path(target).name
        record.write_text(json.dumps({"version": _RECORD_VERSION, "size": partial.stat().st_size,
                                      "sha256": _sha256(partial), "compiler": compiler, "flags": _flags()}))
        # library first: a reader that meets the new library with the old record rebuilds under the lock, and
        # finds both new by then
        os.replace(partial, target)
        os.replace(record, _record_path(target))


def _writable(folder: Path) -> bool:
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError:
        return False
    return os.access(folder, os.W_OK)


def build(force: bool = False) -> Path:
    """The verified library for this machine: the cached one, or a fresh build (``force``: always rebuild).

    A damaged cached library is rebuilt. A cache folder that cannot be written falls back to the temporary folder.
    Raises RuntimeError when it must compile and cannot (no compiler, compiler errors).
    """
    target = library_path()
    if not force and verify(target) is None:
        return target
    if not _writable(target.parent):
        fallback = library_path(Path(tempfile.gettempdir()) / f"mvsmamba-kernels-{os.getuid()}"
                                if hasattr(os, "getuid") else Path(tempfile.gettempdir()) / "mvsmamba-kernels")
        if not force and verify(fallback) is None:
            return fallback
        if not _writable(fallback.parent):
            raise RuntimeError(f"neither {target.parent} nor {fallback.parent} can be written")
        target = fallback
    with _build_lock(target):
        if force or verify(target) is not None:  # another process may have built it while we waited
            _compile(target)
    problem = verify(target)
    if problem is not None:
        raise RuntimeError(f"the freshly built kernel does not verify: {problem}")
    return target


def _fix_for(reason: str) -> str:
    if "no C++ compiler" in reason:
        return ("install g++ (or set CXX), or build it ahead on a machine like this one with "
                "`mvsmamba-build-cpu-kernel` and copy the cache folder")
    if "compiling" in reason:
        return "see the compiler's message; MVSMAMBA_KERNEL_FLAGS adds flags (e.g. -mno-avx512f)"
    return f"check {cache_dir()} (MVSMAMBA_KERNEL_CACHE chooses another folder)"


@functools.lru_cache(maxsize=None)
def _load() -> tuple[Optional[ctypes.CDLL], Optional[str]]:
    if os.environ.get("MVSMAMBA_CPU_KERNEL", "1") == "0":
        return None, "disabled by MVSMAMBA_CPU_KERNEL=0"
    try:
        library = ctypes.CDLL(str(build()))
        for name in _FUNCTIONS:
            getattr(library, name).restype = ctypes.c_int
    except Exception as error:  # noqa: BLE001 - any failure means: use the PyTorch backend, and say so
        reason = f"{type(error).__name__}: {error}"
        warnings.warn(f"the C++ CPU kernel is unavailable ({reason.splitlines()[0]}); the selective scan and the "
                      f"causal convolution run in pure PyTorch, several times slower. Fix: {_fix_for(reason)}; "
                      "MVSMAMBA_CPU_KERNEL=0 uses PyTorch without this warning", KernelUnavailableWarning,
                      stacklevel=3)
        return None, reason
    return library, None


def load() -> Optional[ctypes.CDLL]:
    """The loaded kernel library, or None when it cannot be built or is disabled (see :func:`unavailable_reason`)."""
    return _load()[0]


@torch.compiler.assume_constant_result
def available() -> bool:
    """Whether the kernel is loaded: :func:`load` is not None (a constant to ``torch.compile``, which does not trace
    into the build)."""
    return load() is not None


def unavailable_reason() -> Optional[str]:
    """Why :func:`load` returns None, or None when the kernel is there."""
    return _load()[1]


def lanes_width() -> int:
    """Channels per vector of the loaded build's lanes path: 16 (AVX-512), 8 (AVX2), 0 (none, or no kernel)."""
    library = load()
    return 0 if library is None else int(library.mvsmamba_lanes_width())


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
