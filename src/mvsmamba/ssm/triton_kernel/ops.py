"""The Triton scan as PyTorch operators (``torch.library.custom_op``): ``mvsmamba::triton_scan_forward`` and
``mvsmamba::triton_scan_backward``, with fake implementations (``torch.compile`` traces through them without a
graph break) and the forward's autograd registered, like the C++ CPU operators.

The forward keeps, for the backward, the state entering every chunk of ``chunk`` steps and every chunk's delta
sum: (batch, dim, L / chunk, N) and (batch, dim, L / chunk), never a (batch, dim, L, N) tensor.
"""
from __future__ import annotations

from typing import Optional

import torch
from torch import Tensor

from mvsmamba.ssm import triton_kernel
from mvsmamba.ssm.cpu_kernel import ops as cpu_ops

__all__ = ["DEFAULT_CHUNK", "DTYPES", "MAX_STATE", "scan_backward", "scan_forward", "selective_scan"]

#: steps per chunk: the backward keeps a chunk's states in registers, (chunk, rows, N), so it stays small
DEFAULT_CHUNK = 16
DTYPES = (torch.float32, torch.float64)
MAX_STATE = 256
# elements of a program's (rows, N) state tile when compiled; the backward's (chunk, rows, N) history of states
# bounds its rows more tightly. The interpreter takes every row at once: its cost is per program step, not per
# element.
_TILE, _BACKWARD_TILE, _INTERPRETED_TILE = 1024, 256, 1 << 14


def _require(condition: bool, op: str, message: str) -> None:
    if not condition:
        raise ValueError(f"mvsmamba::{op}: {message}")


def _check(op: str, u: Tensor, delta: Tensor, A: Tensor, B: Tensor, C: Tensor, D: Optional[Tensor],
           z: Optional[Tensor], delta_bias: Optional[Tensor], chunk: int) -> tuple[int, int, int, int, int]:
    """(batch, dim, L, N, G) of a valid call, else ValueError."""
    _require(u.dtype in DTYPES, op, f"computes in float32 or float64, got {u.dtype}")
    for name, t in dict(u=u, delta=delta, A=A, B=B, C=C, D=D, z=z, delta_bias=delta_bias).items():
        if t is None:
            continue
        _require(t.dtype == u.dtype, op, f"{name} must be {u.dtype} like u, got {t.dtype}")
        _require(t.device == u.device, op, f"{name} must be on {u.device} like u, got {t.device}")
        _require(t.is_contiguous(), op, f"{name} must be contiguous")
    _require(u.is_cuda or triton_kernel.interpreted(), op,
             f"compiled Triton programs need CUDA tensors, got {u.device} (set TRITON_INTERPRET=1 before the first "
             "scan to interpret them on the CPU)")
    _require(chunk > 0 and chunk & (chunk - 1) == 0, op, f"chunk must be a power of two, got {chunk}")
    _require(u.dim() == 3 and u.shape[-1] > 0, op, f"u must be (batch, dim, L > 0), got {tuple(u.shape)}")
    return cpu_ops.check_scan_shapes(op, u, delta, A, B, C, D, z, delta_bias, MAX_STATE)


def _next_power_of_2(n: int) -> int:
    return 1 << max(0, int(n - 1).bit_length())


def _blocks(dim: int, n_chunks: int, d_state: int, per_group: int, rows: int) -> dict[str, int]:
    """Tile sizes: BLOCK_N (the states, padded to a power of two), ROWS of the chunk passes, ROWS of the backward's
    gradient pass, CHANNELS of the carries. ``rows`` > 0 sets both ROWS (the tests' way to every tiling)."""
    block_n = _next_power_of_2(d_state)
    all_rows = _next_power_of_2(dim * n_chunks)
    if triton_kernel.interpreted():
        cap = max(1, _INTERPRETED_TILE // block_n)
        forward_rows = backward_rows = min(all_rows, cap)
        channels = min(_next_power_of_2(dim), cap)
    else:
        forward_rows = min(all_rows, max(1, _TILE // block_n))
        backward_rows = min(all_rows, max(1, _BACKWARD_TILE // block_n))
        # rows that are channels of one group let the backward sum B's and C's gradients before its atomic adds
        fitting = per_group & -per_group  # the largest power of two dividing per_group
        if fitting >= 4:
            backward_rows = min(backward_rows, fitting)
        channels = min(_next_power_of_2(dim), max(1, _TILE // block_n))
    if rows > 0:
        forward_rows = backward_rows = rows
    return dict(BLOCK_N=block_n, ROWS=forward_rows, BACKWARD_ROWS=backward_rows, CHANNELS=channels)


def _flags(D, z, delta_bias, delta_softplus) -> dict[str, bool]:
    return dict(HAS_D=D is not None, HAS_Z=z is not None, HAS_BIAS=delta_bias is not None,
                SOFTPLUS=bool(delta_softplus))


@torch.library.custom_op("mvsmamba::triton_scan_forward", mutates_args=())
def scan_forward(u: Tensor, delta: Tensor, A: Tensor, B: Tensor, C: Tensor, D: Optional[Tensor],
                 z: Optional[Tensor], delta_bias: Optional[Tensor], delta_softplus: bool, chunk: int,
                 rows: int) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    """y (batch, dim, L), the last state (batch, dim, N), the state entering every chunk (batch, dim, n_chunks, N)
    and every chunk's delta sum (batch, dim, n_chunks); B, C (batch, G, N, L). ``rows`` 0 chooses the tiling."""
    batch, dim, length, d_state, groups = _check("triton_scan_forward", u, delta, A, B, C, D, z, delta_bias, chunk)
    programs = triton_kernel.load()
    n_chunks = -(-length // chunk)
    blocks = _blocks(dim, n_chunks, d_state, dim // groups, rows)
    flags = _flags(D, z, delta_bias, delta_softplus)
    starts = u.new_empty(batch, dim, n_chunks, d_state)
    dsum = u.new_empty(batch, dim, n_chunks)
    y, last = torch.empty_like(u), u.new_empty(batch, dim, d_state)
    absent = u  # a pointer for an absent tensor, never read (its flag is off)
    sizes = (dim, length, d_state, groups, n_chunks, dim // groups)
    chunk_grid = (-(-dim * n_chunks // blocks["ROWS"]), batch)
    with triton_kernel.launching():
        programs.chunk_ends[chunk_grid](u, delta, A, B, absent if delta_bias is None else delta_bias, starts, dsum,
                                        *sizes, T=chunk, ROWS=blocks["ROWS"], BLOCK_N=blocks["BLOCK_N"],
                                        HAS_BIAS=flags["HAS_BIAS"], SOFTPLUS=flags["SOFTPLUS"])
        programs.carry[(-(-dim // blocks["CHANNELS"]), batch)](A, starts, dsum, dim, d_state, n_chunks,
                                                              CHANNELS=blocks["CHANNELS"], BLOCK_N=blocks["BLOCK_N"])
        programs.chunk_outputs[chunk_grid](u, delta, A, B, C, *(absent if t is None else t for t in (D, z, delta_bias)),
                                           starts, y, last, *sizes, T=chunk, ROWS=blocks["ROWS"],
                                           BLOCK_N=blocks["BLOCK_N"], **flags)
    return y, last, starts, dsum


@scan_forward.register_fake
def _(u, delta, A, B, C, D, z, delta_bias, delta_softplus, chunk, rows):
    batch, dim, length = u.shape
    n_chunks = -(-length // chunk)
    return (torch.empty_like(u), u.new_empty(batch, dim, A.shape[1]), u.new_empty(batch, dim, n_chunks, A.shape[1]),
            u.new_empty(batch, dim, n_chunks))


@torch.library.custom_op("mvsmamba::triton_scan_backward", mutates_args=())
def scan_backward(u: Tensor, delta: Tensor, A: Tensor, B: Tensor, C: Tensor, D: Optional[Tensor],
                  z: Optional[Tensor], delta_bias: Optional[Tensor], starts: Tensor, dsum: Tensor, grad_y: Tensor,
                  grad_last: Optional[Tensor], delta_softplus: bool, chunk: int,
                  rows: int) -> tuple[Tensor, Tensor, Tensor, Tensor, Tensor, Tensor, Tensor, Tensor]:
    """Gradients of u, delta, A, B, C, D, z, delta_bias (empty for an absent argument) from the forward's chunk
    starts and delta sums."""
    op = "triton_scan_backward"
    batch, dim, length, d_state, groups = _check(op, u, delta, A, B, C, D, z, delta_bias, chunk)
    n_chunks = -(-length // chunk)
    _require(starts.shape == (batch, dim, n_chunks, d_state) and dsum.shape == (batch, dim, n_chunks), op,
             "starts and dsum must be the forward's")
    _require(grad_y.shape == u.shape and grad_y.dtype == u.dtype and grad_y.is_contiguous(), op,
             "grad_y must be contiguous, with u's shape and dtype")
    _require(grad_last is None or (grad_last.shape == (batch, dim, d_state) and grad_last.dtype == u.dtype
                                   and grad_last.is_contiguous()), op, "grad_last must be the last state's")
    programs = triton_kernel.load()
    blocks = _blocks(dim, n_chunks, d_state, dim // groups, rows)
    flags = _flags(D, z, delta_bias, delta_softplus)
    absent = u
    optional = tuple(absent if t is None else t for t in (D, z, delta_bias))
    sizes = (dim, length, d_state, groups, n_chunks, dim // groups)
    adjoint = torch.empty_like(starts)
    grad_u, grad_delta = torch.empty_like(u), torch.empty_like(u)
    # accumulated by atomic adds
    grad_A, grad_B, grad_C = torch.zeros_like(A), torch.zeros_like(B), torch.zeros_like(C)
    grad_D = u.new_zeros(dim) if D is not None else u.new_empty(0)
    grad_bias = u.new_zeros(dim) if delta_bias is not None else u.new_empty(0)
    grad_z = torch.empty_like(u) if z is not None else u.new_empty(0)
    backward_rows = blocks["BACKWARD_ROWS"]
    with triton_kernel.launching():
        programs.chunk_adjoints[(-(-dim * n_chunks // blocks["ROWS"]), batch)](
            u, delta, A, C, optional[1], optional[2], grad_y, adjoint, *sizes, T=chunk, ROWS=blocks["ROWS"],
            BLOCK_N=blocks["BLOCK_N"], HAS_Z=flags["HAS_Z"], HAS_BIAS=flags["HAS_BIAS"], SOFTPLUS=flags["SOFTPLUS"])
        programs.carry_back[(-(-dim // blocks["CHANNELS"]), batch)](
            A, adjoint, dsum, absent if grad_last is None else grad_last, dim, d_state, n_chunks,
            CHANNELS=blocks["CHANNELS"], BLOCK_N=blocks["BLOCK_N"], HAS_GRAD_LAST=grad_last is not None)
        programs.chunk_grads[(-(-dim * n_chunks // backward_rows), batch)](
            u, delta, A, B, C, *optional, starts, adjoint, grad_y, grad_u, grad_delta, grad_A, grad_B, grad_C,
            absent if D is None else grad_D, absent if z is None else grad_z,
            absent if delta_bias is None else grad_bias, *sizes, T=chunk, ROWS=backward_rows,
            BLOCK_N=blocks["BLOCK_N"], ONE_GROUP=(dim // groups) % backward_rows == 0, **flags)
    return grad_u, grad_delta, grad_A, grad_B, grad_C, grad_D, grad_z, grad_bias


@scan_backward.register_fake
def _(u, delta, A, B, C, D, z, delta_bias, starts, dsum, grad_y, grad_last, delta_softplus, chunk, rows):
    return (torch.empty_like(u), torch.empty_like(u), torch.empty_like(A), torch.empty_like(B), torch.empty_like(C),
            *(u.new_empty(0) if t is None else torch.empty_like(t) for t in (D, z, delta_bias)))


def _scan_setup(ctx, inputs, output) -> None:
    u, delta, A, B, C, D, z, delta_bias, delta_softplus, chunk, rows = inputs
    ctx.save_for_backward(u, delta, A, B, C, D, z, delta_bias, output[2], output[3])
    ctx.delta_softplus, ctx.chunk, ctx.rows = delta_softplus, chunk, rows
    ctx.present = tuple(t is not None for t in (D, z, delta_bias))


def _scan_grad(ctx, grad_y, grad_last, grad_starts, grad_dsum):
    u, delta, A, B, C, D, z, delta_bias, starts, dsum = ctx.saved_tensors
    grad_y = torch.zeros_like(u) if grad_y is None else grad_y.to(u.dtype).contiguous()
    grad_last = None if grad_last is None else grad_last.to(u.dtype).contiguous()
    grads = scan_backward(u, delta, A, B, C, D, z, delta_bias, starts, dsum, grad_y, grad_last, ctx.delta_softplus,
                          ctx.chunk, ctx.rows)
    optional = [g if present else None for g, present in zip(grads[5:], ctx.present)]
    return (*grads[:5], *optional, None, None, None)


scan_forward.register_autograd(_scan_grad, setup_context=_scan_setup)


def selective_scan(u: Tensor, delta: Tensor, A: Tensor, B: Tensor, C: Tensor, D: Optional[Tensor],
                   z: Optional[Tensor], delta_bias: Optional[Tensor], delta_softplus: bool,
                   chunk: int = DEFAULT_CHUNK, rows: int = 0) -> tuple[Tensor, Tensor]:
    """(y, last state) by the Triton programs; B, C (batch, G, N, L); all contiguous, of one dtype and device."""
    y, last, _, _ = scan_forward(u, delta, A, B, C, D, z, delta_bias, bool(delta_softplus), int(chunk), int(rows))
    return y, last
