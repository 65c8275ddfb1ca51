"""How the process gets its CPU memory from the OS.

glibc's malloc maps every block above 32 MB afresh and gives it back on free, so each large CPU tensor costs one page
fault per 4 KB page on its first touch, every time it is allocated; a 5-view 512x640 inference allocates about
2.5 GB of such tensors. :func:`retain_freed_memory` keeps freed memory in the process for reuse instead, at the
price of a higher peak RSS (from fragmentation, varying from run to run; docs/benchmarks.md has the figures).
eval.py keeps freed memory by default; train.py does not: the peak RSS of a training run is what decides whether it
fits.
"""
from __future__ import annotations

import ctypes
import ctypes.util
import logging
import platform

log = logging.getLogger(__name__)

# mallopt parameters (glibc's malloc.h): no block gets its own mapping, and the heap is never trimmed
# (mallopt(3): "setting M_TRIM_THRESHOLD to -1 disables trimming completely")
_M_TRIM_THRESHOLD, _M_MMAP_MAX = -1, -4
_KEEP_FREED = {_M_MMAP_MAX: 0, _M_TRIM_THRESHOLD: -1}

__all__ = ["configure", "retain_freed_memory"]


def _glibc() -> ctypes.CDLL | None:
    if platform.system() != "Linux" or platform.libc_ver()[0] != "glibc":
        return None
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
    except OSError:
        return None
    return libc if hasattr(libc, "mallopt") else None


def retain_freed_memory() -> bool:
    """Make glibc malloc serve every block from its heaps (no mmap per large block) and never trim them, so the
    memory of freed tensors is reused without new page faults. Applies to the whole process from now on, for good
    (and to processes it forks, such as data-loader workers); allocations made before keep their mapping.

    Returns True where it took effect; False (and nothing changes) off glibc, e.g. on macOS, Windows or musl, whose
    allocators keep freed memory of their own accord or cannot be told to.
    """
    libc = _glibc()
    if libc is None:
        return False
    libc.mallopt.argtypes = (ctypes.c_int, ctypes.c_int)
    libc.mallopt.restype = ctypes.c_int
    applied = all(libc.mallopt(parameter, value) == 1 for parameter, value in _KEEP_FREED.items())
    if not applied:
        log.warning("glibc refused the malloc settings %s (mallopt parameter: value)", _KEEP_FREED)
    return applied


def configure(cfg) -> bool:
    """What an entry point's config (``retain_freed_memory``, conf/train.yaml and conf/eval.yaml) asks of the
    process's memory; whether freed memory is now kept."""
    return bool(cfg.get("retain_freed_memory", False)) and retain_freed_memory()
