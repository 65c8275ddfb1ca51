"""Causal depth-wise 1-d convolution with an optional silu: the convolution in front of every Mamba scan.

:func:`causal_conv1d` has the contract of ``causal_conv1d_fn`` of the causal-conv1d package (mamba-ssm's companion):
x (batch, channels, L), weight (channels, K), bias (channels,) or None, activation None or "silu" ->
``act(bias + sum_j weight[:, j] x[:, :, t - K + 1 + j])`` with zeros before the start; it equals
``F.conv1d(x, weight[:, None], bias, padding=K - 1, groups=channels)[..., :L]`` followed by the activation.

Backends: ``"cpu"``, one pass of the fused C++ kernel (``csrc/causal_conv1d_cpu.cpp``, forward and backward; the
backward recomputes the pre-activation instead of keeping it; the operator ``mvsmamba::causal_conv1d_forward``), for
CPU tensors computed in float32/float64 and K <= 16; ``"torch"``, plain PyTorch; ``"auto"`` (the default), the kernel where it applies and PyTorch otherwise.
The computation runs in the widest dtype of x, weight and bias, and the output comes in x's: a bfloat16 x with the
module's float32 weight (autocast) is convolved in float32 and rounded once, as mamba-ssm's kernel does.
"""
from __future__ import annotations

import functools
from typing import Optional

import torch
import torch.nn.functional as F
from torch import Tensor

from mvsmamba.ssm import cpu_kernel
from mvsmamba.ssm.cpu_kernel import ops as kernel_ops

__all__ = ["ACTIVATIONS", "CONV_BACKENDS", "causal_conv1d"]

ACTIVATIONS = (None, "silu")
CONV_BACKENDS = ("auto", "cpu", "torch")


def causal_conv1d(x: Tensor, weight: Tensor, bias: Optional[Tensor] = None, activation: Optional[str] = None, *,
                  backend: str = "auto") -> Tensor:
    """x (batch, channels, L), weight (channels, K) or nn.Conv1d's (channels, 1, K), bias (channels,) or None ->
    (batch, channels, L) in x's dtype; see the module docstring."""
    weight = _check(x, weight, bias, activation, backend)
    silu = activation == "silu"
    tensors = [t for t in (x, weight, bias) if t is not None]
    dtype = functools.reduce(torch.promote_types, (t.dtype for t in tensors))
    kernel = backend != "torch" and _kernel_applies(tensors, weight.shape[1], dtype)
    if backend == "cpu" and not kernel:
        raise ValueError("causal_conv1d: backend 'cpu' needs the compiled kernel "
                         f"({cpu_kernel.unavailable_reason() or 'available'}), CPU tensors computed in float32 or "
                         f"float64 and a kernel width of at most {kernel_ops.MAX_WIDTH}")
    x_, weight_, bias_ = (None if t is None else t.to(dtype) for t in (x, weight, bias))
    if kernel:
        out = kernel_ops.causal_conv1d(x_.contiguous(), weight_.contiguous(),
                                       None if bias_ is None else bias_.contiguous(), silu)
    else:
        out = _torch_conv(x_, weight_, bias_)
        out = F.silu(out) if silu else out
    return out.to(x.dtype)


def _check(x, weight, bias, activation, backend) -> Tensor:
    """Raise ValueError on bad arguments; return weight as (channels, K)."""
    if backend not in CONV_BACKENDS:
        raise ValueError(f"causal_conv1d: unknown backend {backend!r}; valid backends are {', '.join(CONV_BACKENDS)}")
    if activation not in ACTIVATIONS:
        raise ValueError(f"causal_conv1d: activation must be None or 'silu', got {activation!r}")
    if x.dim() != 3:
        raise ValueError(f"causal_conv1d: x must be (batch, channels, L), got shape {tuple(x.shape)}")
    channels = x.shape[1]
    if weight.dim() == 3 and weight.shape[1] == 1:
        weight = weight[:, 0]
    if weight.dim() != 2 or weight.shape[0] != channels or weight.shape[1] == 0:
        raise ValueError(f"causal_conv1d: weight must be (channels={channels}, K) or ({channels}, 1, K), "
                         f"got shape {tuple(weight.shape)}")
    if bias is not None and tuple(bias.shape) != (channels,):
        raise ValueError(f"causal_conv1d: bias must be (channels,) = ({channels},), got shape {tuple(bias.shape)}")
    return weight


def _kernel_applies(tensors: list[Tensor], width: int, dtype: torch.dtype) -> bool:
    """tensors: x, weight and bias (if any); dtype: the one they are computed in."""
    return (all(t.device.type == "cpu" for t in tensors) and dtype in kernel_ops.DTYPES and width <= kernel_ops.MAX_WIDTH
            and tensors[0].shape[-1] > 0 and cpu_kernel.available())


def _torch_conv(x: Tensor, weight: Tensor, bias: Optional[Tensor]) -> Tensor:
    """The convolution in plain PyTorch, all three in one dtype. Without autograd, ``F.conv1d`` is the fast forward
    (autocast off, which would lower it to half precision); under autograd K shifted multiply-adds replace it,
    because its CPU backward for thousands of one-channel groups is about 5x slower than this whole forward and
    backward."""
    width, length = weight.shape[-1], x.shape[-1]
    if not (torch.is_grad_enabled() and any(t is not None and t.requires_grad for t in (x, weight, bias))):
        with torch.autocast(x.device.type, enabled=False):
            return F.conv1d(x, weight[:, None], bias, padding=width - 1, groups=x.shape[1])[..., :length]
    padded = F.pad(x, (width - 1, 0))
    first = padded[..., :length]
    out = first * weight[:, :1] if bias is None else torch.addcmul(bias[:, None], first, weight[:, :1])
    for j in range(1, width):
        out = torch.addcmul(out, padded[..., j:j + length], weight[:, j:j + 1])
    return out
