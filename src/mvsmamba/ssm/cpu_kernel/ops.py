"""The C++ CPU kernels as PyTorch operators (``torch.library.custom_op``): ``mvsmamba::selective_scan_forward``,
``mvsmamba::selective_scan_backward``, ``mvsmamba::causal_conv1d_forward``, ``mvsmamba::causal_conv1d_backward``.

Each has a fake (meta) implementation, so that ``torch.compile`` traces through it without a graph break, and the
forwards have their autograd registered. Every call's arguments are checked here, next to the ctypes call
(device, dtype, contiguity, sizes): a wrong caller gets a ValueError, never a kernel reading out of bounds. The
library itself is loaded by :mod:`mvsmamba.ssm.cpu_kernel` (ctypes, built on first use), so nothing is compiled
against torch's C++ ABI.
"""
from __future__ import annotations

from typing import Optional

import torch
from torch import Tensor

from mvsmamba.ssm import cpu_kernel

__all__ = ["CHUNK", "DTYPES", "MAX_STATE", "MAX_WIDTH", "causal_conv1d", "selective_scan"]

#: steps per checkpoint of the scan's state: the backward rescans one chunk at a time from there
CHUNK = 64
DTYPES = {torch.float32: "f32", torch.float64: "f64"}
#: the scan kernel's stack buffers hold this many states; the convolution kernel's taps this many
MAX_STATE, MAX_WIDTH = 256, 16


# ------------------------------------------------------------------------------------------------ argument checks

def _require(condition: bool, op: str, message: str) -> None:
    if not condition:
        raise ValueError(f"mvsmamba::{op}: {message}")


def _check_tensors(op: str, dtype: torch.dtype, **tensors: Optional[Tensor]) -> None:
    _require(dtype in DTYPES, op, f"computes in float32 or float64, got {dtype}")
    for name, t in tensors.items():
        if t is None:
            continue
        _require(t.device.type == "cpu", op, f"{name} must be a CPU tensor, got {t.device}")
        _require(t.dtype == dtype, op, f"{name} must be {dtype} like the first argument, got {t.dtype}")
        _require(t.is_contiguous(), op, f"{name} must be contiguous")


def _check_scan(op: str, u: Tensor, delta: Tensor, A: Tensor, B: Tensor, C: Tensor, D: Optional[Tensor],
                z: Optional[Tensor], delta_bias: Optional[Tensor]) -> tuple[int, int, int, int, int]:
    """(batch, dim, L, N, G) of a valid call, else ValueError."""
    _check_tensors(op, u.dtype, u=u, delta=delta, A=A, B=B, C=C, D=D, z=z, delta_bias=delta_bias)
    return check_scan_shapes(op, u, delta, A, B, C, D, z, delta_bias, MAX_STATE)


def check_scan_shapes(op: str, u: Tensor, delta: Tensor, A: Tensor, B: Tensor, C: Tensor, D: Optional[Tensor],
                      z: Optional[Tensor], delta_bias: Optional[Tensor],
                      max_state: int) -> tuple[int, int, int, int, int]:
    """(batch, dim, L, N, G) of the operators' layout (B, C (batch, G, N, L)), else ValueError naming ``op``."""
    _require(u.dim() == 3, op, f"u must be (batch, dim, L), got {tuple(u.shape)}")
    batch, dim, length = u.shape
    _require(A.dim() == 2 and A.shape[0] == dim, op, f"A must be (dim={dim}, N), got {tuple(A.shape)}")
    d_state = A.shape[1]
    _require(0 < d_state <= max_state, op, f"N must be 1..{max_state}, got {d_state}")
    _require(B.dim() == 4 and B.shape[0] == batch and B.shape[2:] == (d_state, length) and B.shape[1] > 0
             and dim % B.shape[1] == 0, op, f"B must be (batch, G, N, L) with G dividing dim, got {tuple(B.shape)}")
    _require(C.shape == B.shape, op, f"C must have B's shape {tuple(B.shape)}, got {tuple(C.shape)}")
    for name, t, shape in (("delta", delta, u.shape), ("z", z, u.shape), ("D", D, (dim,)),
                           ("delta_bias", delta_bias, (dim,))):
        _require(t is None or tuple(t.shape) == tuple(shape), op,
                 f"{name} must be {tuple(shape)}, got {None if t is None else tuple(t.shape)}")
    return batch, dim, length, d_state, B.shape[1]


def _check_conv(op: str, x: Tensor, weight: Tensor, bias: Optional[Tensor]) -> tuple[int, int, int, int]:
    """(batch, channels, L, K) of a valid call, else ValueError."""
    _check_tensors(op, x.dtype, x=x, weight=weight, bias=bias)
    _require(x.dim() == 3, op, f"x must be (batch, channels, L), got {tuple(x.shape)}")
    batch, channels, length = x.shape
    _require(weight.dim() == 2 and weight.shape[0] == channels and 0 < weight.shape[1] <= MAX_WIDTH, op,
             f"weight must be (channels={channels}, K <= {MAX_WIDTH}), got {tuple(weight.shape)}")
    _require(bias is None or tuple(bias.shape) == (channels,), op, f"bias must be ({channels},)")
    return batch, channels, length, weight.shape[1]


def _call(function: str, *args) -> None:
    status = cpu_kernel.call(function, *args)
    if status != 0:
        raise RuntimeError(f"{function} refused its arguments (status {status})")


def _time_major(x: Tensor) -> Tensor:
    """(batch, G, N, L) -> (batch, G, L, N), contiguous: the layout of the per-channel kernels."""
    return x.transpose(-1, -2).contiguous()


# ------------------------------------------------------------------------------------------------ selective scan

@torch.library.custom_op("mvsmamba::selective_scan_forward", mutates_args=(), device_types="cpu")
def scan_forward(u: Tensor, delta: Tensor, A: Tensor, B: Tensor, C: Tensor, D: Optional[Tensor],
                 z: Optional[Tensor], delta_bias: Optional[Tensor], delta_softplus: bool,
                 keep_checkpoints: bool) -> tuple[Tensor, Tensor, Tensor]:
    """y (batch, dim, L), the last state (batch, dim, N) and the state every :data:`CHUNK` steps (batch, dim,
    ceil(L / CHUNK), N; empty unless ``keep_checkpoints``) of the scan; B, C (batch, G, N, L)."""
    batch, dim, length, d_state, groups = _check_scan("selective_scan_forward", u, delta, A, B, C, D, z, delta_bias)
    sizes = (batch, dim, length, d_state, groups, CHUNK, bool(delta_softplus))
    y, last = u.new_empty(batch, dim, length), u.new_empty(batch, dim, d_state)
    # zeros: the kernel leaves the first chunk's entry (the zero state) unwritten on some paths, and an operator's
    # outputs must not depend on what the allocator left there
    checkpoints = u.new_zeros(batch, dim, -(-length // CHUNK), d_state) if keep_checkpoints else u.new_empty(0)
    kept = checkpoints if keep_checkpoints else None
    # the channels-in-lanes path reads B and C as they are; where it does not apply (it says so), the per-channel
    # forward reads them time-major
    if u.dtype != torch.float32 or cpu_kernel.call("mvsmamba_scan_forward_lanes_f32", u, delta, A, B, C, D, z,
                                                   delta_bias, y, last, kept, *sizes) != 0:
        _call(f"mvsmamba_scan_forward_{DTYPES[u.dtype]}", u, delta, A, _time_major(B), _time_major(C), D, z,
              delta_bias, y, last, kept, *sizes)
    return y, last, checkpoints


@scan_forward.register_fake
def _(u, delta, A, B, C, D, z, delta_bias, delta_softplus, keep_checkpoints):
    batch, dim, length = u.shape
    d_state = A.shape[1]
    checkpoints = (u.new_empty(batch, dim, -(-length // CHUNK), d_state) if keep_checkpoints else u.new_empty(0))
    return u.new_empty(batch, dim, length), u.new_empty(batch, dim, d_state), checkpoints


@torch.library.custom_op("mvsmamba::selective_scan_backward", mutates_args=(), device_types="cpu")
def scan_backward(u: Tensor, delta: Tensor, A: Tensor, B: Tensor, C: Tensor, D: Optional[Tensor],
                  z: Optional[Tensor], delta_bias: Optional[Tensor], checkpoints: Tensor, grad_y: Tensor,
                  grad_last: Optional[Tensor], delta_softplus: bool) -> tuple[Tensor, Tensor, Tensor, Tensor, Tensor,
                                                                              Tensor, Tensor, Tensor]:
    """Gradients of u, delta, A, B, C, D, z, delta_bias (empty for an absent argument) from the forward's
    checkpoints."""
    batch, dim, length, d_state, groups = _check_scan("selective_scan_backward", u, delta, A, B, C, D, z,
                                                      delta_bias)
    _check_tensors("selective_scan_backward", u.dtype, checkpoints=checkpoints, grad_y=grad_y, grad_last=grad_last)
    _require(checkpoints.shape == (batch, dim, -(-length // CHUNK), d_state), "selective_scan_backward",
             f"checkpoints must be the forward's, got {tuple(checkpoints.shape)}")
    _require(grad_y.shape == u.shape and (grad_last is None or grad_last.shape == (batch, dim, d_state)),
             "selective_scan_backward", "grad_y must have u's shape and grad_last the last state's")
    B_t, C_t = _time_major(B), _time_major(C)
    grad_u, grad_delta = torch.empty_like(u), torch.empty_like(u)
    grad_A = u.new_empty(batch, dim, d_state)  # per batch element, summed below (as grad_D, grad_delta_bias)
    grad_B_t, grad_C_t = torch.empty_like(B_t), torch.empty_like(C_t)
    grad_D = None if D is None else u.new_empty(batch, dim)
    grad_z = None if z is None else torch.empty_like(z)
    grad_bias = None if delta_bias is None else u.new_empty(batch, dim)
    _call(f"mvsmamba_scan_backward_{DTYPES[u.dtype]}", u, delta, A, B_t, C_t, D, z, delta_bias, checkpoints, grad_y,
          grad_last, grad_u, grad_delta, grad_A, grad_B_t, grad_C_t, grad_D, grad_z, grad_bias, batch, dim, length,
          d_state, groups, CHUNK, bool(delta_softplus))
    # an absent argument's gradient is an empty tensor of its own (outputs must not alias each other)
    return (grad_u, grad_delta, grad_A.sum(0), grad_B_t.transpose(-1, -2).contiguous(),
            grad_C_t.transpose(-1, -2).contiguous(), u.new_empty(0) if D is None else grad_D.sum(0),
            u.new_empty(0) if z is None else grad_z, u.new_empty(0) if delta_bias is None else grad_bias.sum(0))


@scan_backward.register_fake
def _(u, delta, A, B, C, D, z, delta_bias, checkpoints, grad_y, grad_last, delta_softplus):
    return (torch.empty_like(u), torch.empty_like(u), torch.empty_like(A), torch.empty_like(B), torch.empty_like(C),
            *(u.new_empty(0) if t is None else torch.empty_like(t) for t in (D, z, delta_bias)))


def _scan_setup(ctx, inputs, output) -> None:
    u, delta, A, B, C, D, z, delta_bias, delta_softplus, _ = inputs
    ctx.save_for_backward(u, delta, A, B, C, D, z, delta_bias, output[2])
    ctx.delta_softplus = delta_softplus
    ctx.present = tuple(t is not None for t in (D, z, delta_bias))


def _scan_grad(ctx, grad_y, grad_last, grad_checkpoints):
    u, delta, A, B, C, D, z, delta_bias, checkpoints = ctx.saved_tensors
    grad_y = torch.zeros_like(u) if grad_y is None else grad_y.to(u.dtype).contiguous()
    grad_last = None if grad_last is None else grad_last.to(u.dtype).contiguous()
    grads = scan_backward(u, delta, A, B, C, D, z, delta_bias, checkpoints, grad_y, grad_last, ctx.delta_softplus)
    optional = [g if present else None for g, present in zip(grads[5:], ctx.present)]
    return (*grads[:5], *optional, None, None)


scan_forward.register_autograd(_scan_grad, setup_context=_scan_setup)


def selective_scan(u: Tensor, delta: Tensor, A: Tensor, B: Tensor, C: Tensor, D: Optional[Tensor],
                   z: Optional[Tensor], delta_bias: Optional[Tensor], delta_softplus: bool) -> tuple[Tensor, Tensor]:
    """(y, last state) by the kernel; B, C (batch, G, N, L); all contiguous CPU tensors of one dtype."""
    keep = torch.is_grad_enabled() and any(t is not None and t.requires_grad
                                           for t in (u, delta, A, B, C, D, z, delta_bias))
    y, last, _ = scan_forward(u, delta, A, B, C, D, z, delta_bias, bool(delta_softplus), keep)
    return y, last


# ------------------------------------------------------------------------------------------------ causal conv1d

@torch.library.custom_op("mvsmamba::causal_conv1d_forward", mutates_args=(), device_types="cpu")
def conv_forward(x: Tensor, weight: Tensor, bias: Optional[Tensor], silu: bool) -> Tensor:
    """act(bias + causal depth-wise convolution of x (batch, channels, L) with weight (channels, K))."""
    batch, channels, length, width = _check_conv("causal_conv1d_forward", x, weight, bias)
    out = torch.empty_like(x)
    _call(f"mvsmamba_causal_conv1d_forward_{DTYPES[x.dtype]}", x, weight, bias, out, batch, channels, length, width,
          bool(silu))
    return out


@conv_forward.register_fake
def _(x, weight, bias, silu):
    return torch.empty_like(x)


@torch.library.custom_op("mvsmamba::causal_conv1d_backward", mutates_args=(), device_types="cpu")
def conv_backward(x: Tensor, weight: Tensor, bias: Optional[Tensor], grad_out: Tensor,
                  silu: bool) -> tuple[Tensor, Tensor, Tensor]:
    """Gradients of x, weight and bias (empty without a bias); the pre-activation is recomputed from x."""
    batch, channels, length, width = _check_conv("causal_conv1d_backward", x, weight, bias)
    _check_tensors("causal_conv1d_backward", x.dtype, grad_out=grad_out)
    _require(grad_out.shape == x.shape, "causal_conv1d_backward", "grad_out must have x's shape")
    grad_x = torch.empty_like(x)
    grad_weight = x.new_empty(batch, channels, width)  # per batch element, summed below
    grad_bias = None if bias is None else x.new_empty(batch, channels)
    _call(f"mvsmamba_causal_conv1d_backward_{DTYPES[x.dtype]}", x, weight, bias, grad_out, grad_x, grad_weight,
          grad_bias, batch, channels, length, width, bool(silu))
    return grad_x, grad_weight.sum(0), x.new_empty(0) if bias is None else grad_bias.sum(0)


@conv_backward.register_fake
def _(x, weight, bias, grad_out, silu):
    return torch.empty_like(x), torch.empty_like(weight), x.new_empty(0) if bias is None else torch.empty_like(bias)


def _conv_setup(ctx, inputs, output) -> None:
    x, weight, bias, silu = inputs
    ctx.save_for_backward(x, weight, bias)
    ctx.silu, ctx.has_bias = silu, bias is not None


def _conv_grad(ctx, grad_out):
    x, weight, bias = ctx.saved_tensors
    grad_x, grad_weight, grad_bias = conv_backward(x, weight, bias, grad_out.to(x.dtype).contiguous(), ctx.silu)
    return grad_x, grad_weight, grad_bias if ctx.has_bias else None, None


conv_forward.register_autograd(_conv_grad, setup_context=_conv_setup)


def causal_conv1d(x: Tensor, weight: Tensor, bias: Optional[Tensor], silu: bool) -> Tensor:
    """The kernel's convolution; all contiguous CPU tensors of one dtype."""
    return conv_forward(x, weight, bias, bool(silu))
