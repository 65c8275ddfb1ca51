"""Optional Triton kernels of the selective scan, for CUDA tensors (:mod:`.kernels`; the operators in :mod:`.ops`).

Triton ships with every CUDA build of PyTorch. Where no CUDA device is (or ``TRITON_INTERPRET=1`` is set), the
programs are loaded into Triton's interpreter instead, which runs them on CPU tensors with NumPy: slow, and the way
the tests prove them exact on a machine without a GPU. The mode is fixed when the programs are first loaded, for the
whole process: :func:`interpreted` says which. Nothing here is imported until a scan asks for the Triton backend.
"""
from __future__ import annotations

import importlib
import os
from contextlib import contextmanager
from types import ModuleType
from typing import Iterator, Optional

import torch

__all__ = ["available", "interpreted", "launching", "load", "unavailable_reason"]


def _interpret_requested() -> bool:
    return os.environ.get("TRITON_INTERPRET", "0").lower() in ("1", "true", "on", "yes")


def _load() -> tuple[Optional[ModuleType], Optional[str], bool]:
    interpret = _interpret_requested() or not torch.cuda.is_available()
    previous = os.environ.get("TRITON_INTERPRET")
    # Triton decides between compiling and interpreting when a program is decorated: set the switch for the
    # import of the programs only, so that nothing else in the process (torch.compile) sees it
    if interpret:
        os.environ["TRITON_INTERPRET"] = "1"
    try:
        module = importlib.import_module("mvsmamba.ssm.triton_kernel.kernels")
    except Exception as error:  # noqa: BLE001 - a broken Triton install raises more than ImportError
        return None, f"{type(error).__name__}: {error}", interpret
    finally:
        if previous is None:
            os.environ.pop("TRITON_INTERPRET", None)
        else:
            os.environ["TRITON_INTERPRET"] = previous
    return module, None, interpret


@contextmanager
def launching() -> Iterator[None]:
    """The context of every launch. Interpreted programs call Triton's own library (``tl.sum``, ``tl.zeros``),
    which Triton compiled as GPU functions when it was imported before this process asked for the interpreter
    (PyTorch imports it early); inside, such a call is interpreted like the program itself. Nothing changes when
    the programs are compiled, or when ``TRITON_INTERPRET=1`` was set before the process started."""
    if not interpreted():
        yield
        return
    from triton.runtime.interpreter import InterpretedFunction  # here: Triton is an optional dependency
    from triton.runtime.jit import JITFunction  # here: Triton is an optional dependency

    original = JITFunction.__call__
    # a JITFunction's __call__ only ever raises ("outside of the scope of a kernel"): nothing else relies on it
    JITFunction.__call__ = lambda self, *args, **kwargs: InterpretedFunction(self.fn)(*args, **kwargs)
    try:
        yield
    finally:
        JITFunction.__call__ = original


# (programs, why not, interpreted), once per process: a global, not a functools cache, so that torch.compile reads
# it instead of tracing into the import
_LOADED: Optional[tuple[Optional[ModuleType], Optional[str], bool]] = None


def _loaded() -> tuple[Optional[ModuleType], Optional[str], bool]:
    global _LOADED
    if _LOADED is None:
        _LOADED = _load()
    return _LOADED


def load() -> Optional[ModuleType]:
    """The module of Triton programs, or None when Triton cannot be imported."""
    return _loaded()[0]


def available() -> bool:
    return load() is not None


def unavailable_reason() -> Optional[str]:
    """Why :func:`load` is None (the import error), or None."""
    return _loaded()[1]


def interpreted() -> bool:
    """True when the programs run in Triton's interpreter (CPU tensors), False when compiled for CUDA tensors."""
    return _loaded()[2]
