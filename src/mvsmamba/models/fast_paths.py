"""The policy for the CPU fast paths of models/: every fast path is a function or method named ``*_fast`` beside the
plain implementation it replaces (named ``*_plain``), computes the same values (tested equal in
tests/models/test_fast_paths.py), and is taken only where :func:`enabled` says so: eager mode (``torch.compile``
optimises the plain code itself) and not switched off (``MVSMAMBA_FAST_PATHS=0``, or :func:`plain_only`, which the
equality tests use). Each call site adds its own condition (CPU, no autograd, batch 1, ...) in one line.

The fast paths, and what each buys on the CPU (docs/benchmarks.md has the figures):

- ``CostRegularizer.forward_fast``: the U-Net's 3-D convolutions of a batch-1 volume as 2-D convolutions over the
  hypotheses, which PyTorch sends to oneDNN instead of its reference loop;
- ``FeatureNet`` in channels-last memory, oneDNN's native layout;
- ``add_upsampled_fast``: the FPN's upsample-and-add one sample at a time, so the full-size upsampled tensor
  never exists whole (inference);
- ``group_correlation_fast``: the correlation accumulated channel by channel, without the (B, C, D, H, W) product
  (inference);
- ``DirectionalMamba.mlp_fast``: the MLP checkpointed, its 4x wider hidden layer recomputed in the backward
  (training memory);
- ``ModulatedDeformConv.deform_fast``: the deformable convolution as one weighted row gather per kernel tap,
  forward and backward (torchvision's CPU kernel is slow, above all its backward).
"""
from __future__ import annotations

import os
from contextlib import contextmanager
from typing import Iterator

import torch

__all__ = ["enabled", "needs_grad", "plain_only"]

_switched_off: list[bool] = [os.environ.get("MVSMAMBA_FAST_PATHS", "1") == "0"]


def enabled() -> bool:
    """Whether fast paths may run: eager mode, not switched off."""
    return not _switched_off[-1] and not torch.compiler.is_compiling()


def needs_grad(*tensors: torch.Tensor | None) -> bool:
    """Whether autograd will want gradients through any of ``tensors``."""
    return torch.is_grad_enabled() and any(t is not None and t.requires_grad for t in tensors)


@contextmanager
def plain_only() -> Iterator[None]:
    """Within the block every fast path gives way to its plain implementation."""
    _switched_off.append(True)
    try:
        yield
    finally:
        _switched_off.pop()
