"""Optional CUDA kernel from the ``mamba-ssm`` package.

This is the only module that imports ``mamba_ssm``. The import is tried lazily, on first use, because the
package pulls in triton and is absent on CPU-only installs; a failed import is remembered, not retried.
"""
from __future__ import annotations

import functools
from typing import Callable, Optional

__all__ = ["cuda_selective_scan", "cuda_unavailable_reason"]


@functools.lru_cache(maxsize=None)
def _load() -> tuple[Optional[Callable], Optional[str]]:
    try:
        from mamba_ssm.ops.selective_scan_interface import selective_scan_fn  # here: an optional dependency, tried once
    except Exception as error:  # noqa: BLE001 - a broken CUDA build raises OSError/RuntimeError, not ImportError
        return None, f"{type(error).__name__}: {error}"
    return selective_scan_fn, None


def cuda_selective_scan() -> Optional[Callable]:
    """mamba-ssm's ``selective_scan_fn``, or None when mamba_ssm cannot be imported."""
    return _load()[0]


def cuda_unavailable_reason() -> Optional[str]:
    """Why :func:`cuda_selective_scan` is None (the import error), or None when the kernel is there."""
    return _load()[1]
