"""The selective scan of Mamba (S6) with interchangeable backends.

Shapes, for every backend (the layout of mamba-ssm's ``selective_scan_fn``):

- ``u``, ``delta``, ``z``: (batch, dim, L)
- ``A``: (dim, N), real
- ``B``, ``C``: (batch, N, L), or grouped (batch, G, N, L) with G dividing dim; channel d uses group d // (dim // G)
- ``D``, ``delta_bias``: (dim,)

With ``delta = softplus(delta + delta_bias)`` (bias and softplus optional), for every (b, d, n)::

    h_t = exp(delta_t * A[d, n]) * h_{t-1} + delta_t * B_t[n] * u_t,    h_{-1} = 0
    y_t = sum_n C_t[n] * h_t[n] + D[d] * u_t,                            y *= silu(z) if z is given

Backends: ``"reference"`` (a sequential loop over L, the test oracle), ``"chunked"`` (fast pure PyTorch, any
device), ``"cpu"`` (a fused C++ kernel for CPU tensors, compiled on first use; see :mod:`mvsmamba.ssm.cpu_kernel`),
``"triton"`` (Triton programs for CUDA tensors, interpreted on the CPU where no GPU is; see
:mod:`mvsmamba.ssm.triton_kernel`) and ``"cuda"`` (mamba-ssm's fused kernel). ``"auto"`` takes, for CUDA tensors,
``"cuda"`` when mamba-ssm imports, else ``"triton"``, else ``"chunked"``; for CPU tensors ``"cpu"`` (which falls back
to ``"chunked"`` without its compiler). ``MVSMAMBA_SCAN_BACKEND=<backend>`` makes ``"auto"`` take that one; each
choice is logged once per process (:func:`auto_backend_choices` says what it is, for the run's record).
"""
from __future__ import annotations

import logging
import math
import os
from typing import Optional, Union

import torch
import torch.nn.functional as F
from torch import Tensor

from mvsmamba.ssm import _external, cpu_kernel, triton_kernel
from mvsmamba.ssm.cpu_kernel import ops as kernel_ops

__all__ = [
    "BACKENDS",
    "FORCE_BACKEND_VARIABLE",
    "auto_backend_choices",
    "available_backends",
    "default_chunk_length",
    "selective_scan",
    "selective_scan_chunked",
    "selective_scan_cpu",
    "selective_scan_reference",
    "selective_scan_triton",
]

BACKENDS = ("auto", "reference", "chunked", "cpu", "triton", "cuda")
#: the environment variable that makes "auto" take one backend
FORCE_BACKEND_VARIABLE = "MVSMAMBA_SCAN_BACKEND"

_log = logging.getLogger(__name__)

ScanOutput = Union[Tensor, tuple[Tensor, Tensor]]

# Upper bound on the elements of the (time, state)-sized work buffers the chunked backward holds at once: it walks
# the chunks in groups that fit, so memory stays bounded for long sequences and large batches. On CPU a small
# budget is also faster (the buffers stay in cache); on a GPU larger groups mean fewer kernel launches.
_BACKWARD_BUFFER_ELEMENTS = 1 << 23
_BACKWARD_BUFFER_ELEMENTS_ACCELERATOR = 1 << 28


def available_backends() -> list[str]:
    """The concrete backends usable in this process ("cpu" when the C++ kernel builds, "triton" when Triton imports
    (compiled for CUDA tensors, or interpreted on CPU tensors where no GPU is: ``triton_kernel.interpreted()``),
    "cuda" only with mamba-ssm and a CUDA device).

    "auto" is always accepted too (module docstring).
    """
    backends = ["reference", "chunked"]
    if cpu_kernel.load() is not None:
        backends.append("cpu")
    if triton_kernel.available():
        backends.append("triton")
    if torch.cuda.is_available() and _external.cuda_selective_scan() is not None:
        backends.append("cuda")
    return backends


# --------------------------------------------------------------------------------------------------------------------
# validation and the parts shared by the PyTorch backends
# --------------------------------------------------------------------------------------------------------------------


def _check_inputs(u, delta, A, B, C, D, z, delta_bias) -> None:
    """Raise ValueError unless the arguments have the layout described in the module docstring."""
    named = {"u": u, "delta": delta, "A": A, "B": B, "C": C, "D": D, "z": z, "delta_bias": delta_bias}
    for name, tensor in named.items():
        if tensor is None:
            continue
        if not isinstance(tensor, Tensor):
            raise ValueError(f"selective_scan: {name} must be a torch.Tensor, got {type(tensor).__name__}")
        if tensor.is_complex() or not tensor.is_floating_point():
            raise ValueError(f"selective_scan: {name} must be a real floating-point tensor, got {tensor.dtype}")
    if u.dim() != 3:
        raise ValueError(f"selective_scan: u must be (batch, dim, L), got shape {tuple(u.shape)}")
    batch, dim, length = u.shape
    for name, tensor in (("delta", delta), ("z", z)):
        if tensor is not None and tensor.shape != u.shape:
            raise ValueError(f"selective_scan: {name} must have u's shape {tuple(u.shape)}, got {tuple(tensor.shape)}")
    if A.dim() != 2 or A.shape[0] != dim:
        raise ValueError(f"selective_scan: A must be (dim={dim}, N), got shape {tuple(A.shape)}")
    d_state = A.shape[1]
    for name, tensor in (("B", B), ("C", C)):
        if tensor.dim() == 3:
            expected = (batch, d_state, length)
            if tuple(tensor.shape) != expected:
                raise ValueError(
                    f"selective_scan: {name} must be (batch, N, L) = {expected}, got {tuple(tensor.shape)}"
                )
        elif tensor.dim() == 4:
            groups = tensor.shape[1]
            if tuple(tensor.shape) != (batch, groups, d_state, length) or groups == 0 or dim % groups:
                raise ValueError(
                    f"selective_scan: grouped {name} must be (batch, G, N, L) = ({batch}, G, {d_state}, {length}) "
                    f"with G dividing dim={dim}, got {tuple(tensor.shape)}"
                )
        else:
            raise ValueError(
                f"selective_scan: {name} must be (batch, N, L) or (batch, G, N, L), got shape {tuple(tensor.shape)}"
            )
    for name, tensor in (("D", D), ("delta_bias", delta_bias)):
        if tensor is not None and tuple(tensor.shape) != (dim,):
            raise ValueError(f"selective_scan: {name} must be (dim,) = ({dim},), got {tuple(tensor.shape)}")


def _compute_dtype(*tensors: Optional[Tensor]) -> torch.dtype:
    """float64 when any input is float64, float32 otherwise (half precision is never accumulated in)."""
    if any(t is not None and t.dtype == torch.float64 for t in tensors):
        return torch.float64
    return torch.float32


def _grouped(x: Tensor, groups: int) -> Tensor:
    """(batch, N, L) or (batch, G, N, L) -> (batch, groups, N, L), repeating each of the G groups groups // G times."""
    if x.dim() == 3:
        x = x.unsqueeze(1)
    if x.shape[1] != groups:
        x = x.repeat_interleave(groups // x.shape[1], dim=1)
    return x


def _effective_delta(delta: Tensor, delta_bias: Optional[Tensor], delta_softplus: bool, dtype: torch.dtype) -> Tensor:
    delta = delta.to(dtype)
    if delta_bias is not None:
        delta = delta + delta_bias.to(dtype)[:, None]
    if delta_softplus:
        delta = F.softplus(delta)
    return delta


def _finish(y: Tensor, u: Tensor, D: Optional[Tensor], z: Optional[Tensor], out_dtype: torch.dtype) -> Tensor:
    """Add the skip term D * u and the silu(z) gate to the scan output y (batch, dim, L)."""
    if D is not None:
        y = y + D.to(y.dtype)[:, None] * u
    if z is not None:
        y = y * F.silu(z.to(y.dtype))
    return y.to(out_dtype)


# --------------------------------------------------------------------------------------------------------------------
# reference backend
# --------------------------------------------------------------------------------------------------------------------


def selective_scan_reference(
    u: Tensor,
    delta: Tensor,
    A: Tensor,
    B: Tensor,
    C: Tensor,
    D: Optional[Tensor] = None,
    z: Optional[Tensor] = None,
    delta_bias: Optional[Tensor] = None,
    delta_softplus: bool = False,
    return_last_state: bool = False,
) -> ScanOutput:
    """The recurrence of the module docstring, one time step at a time; slow, and the oracle for the others.

    Returns y (batch, dim, L) in u's dtype, and with ``return_last_state`` also h_{L-1} (batch, dim, N) in the
    compute dtype (float32, or float64 for float64 inputs).
    """
    _check_inputs(u, delta, A, B, C, D, z, delta_bias)
    dtype = _compute_dtype(u, delta, A, B, C, D, z, delta_bias)
    batch, dim, length = u.shape
    u_c = u.to(dtype)
    delta_c = _effective_delta(delta, delta_bias, delta_softplus, dtype)
    A_c = A.to(dtype)
    # One (N, L) row of B and C per channel.
    B_c = _grouped(B.to(dtype), dim)
    C_c = _grouped(C.to(dtype), dim)

    state = u_c.new_zeros(batch, dim, A.shape[1])
    outputs = []
    # unbind, not indexing: the backward of L index ops would build L full-size gradient tensors
    for delta_t, u_t, B_t, C_t in zip(delta_c.unbind(-1), u_c.unbind(-1), B_c.unbind(-1), C_c.unbind(-1)):
        decay = torch.exp(delta_t[:, :, None] * A_c)
        state = decay * state + (delta_t * u_t)[:, :, None] * B_t
        outputs.append((state * C_t).sum(dim=-1))
    y = torch.stack(outputs, dim=-1) if outputs else u_c.new_zeros(batch, dim, 0)
    y = _finish(y, u_c, D, z, u.dtype)
    return (y, state) if return_last_state else y


# --------------------------------------------------------------------------------------------------------------------
# chunked backend
# --------------------------------------------------------------------------------------------------------------------
#
# L is cut into n_chunks chunks of T steps. Every chunk is scanned step by step, but all chunks at once, so a
# Python loop runs about 2T + n_chunks times instead of L times and each step works on n_chunks times more data:
#   1. scan every chunk (but the last) from a zero state, keeping only its end state;
#   2. carry the true state across chunks: start[c+1] = exp(A * sum(delta in c)) * start[c] + end[c];
#   3. rescan every chunk from its true start state and read out y (and the last state).
# Every factor is exp(delta * A) of a single step or of one chunk's delta sum, so nothing exponentiates a positive
# number (for the usual delta >= 0, A <= 0) and long sequences with large |delta * A| cannot overflow.
# The backward runs the same three passes in reverse on the adjoint state, rescanning states chunk group by
# chunk group instead of storing (batch, dim, L, N) tensors for autograd.
#
# Working layout, "step-major": a (batch, G * K, L) or (batch, G, K, L) tensor becomes (T, n_chunks, batch, G, K),
# so the slice of step j is contiguous and states are (n_chunks, batch, G, dim // G, N).


def default_chunk_length(length: int) -> int:
    """The chunk length T used for a sequence of ``length`` steps: about 1.25 sqrt(L).

    sqrt(L / 2) would minimise the number of Python steps 2T + L/T; somewhat longer chunks were faster on 2 CPU
    cores (batch 4-16, dim 128, N 16, L 100-5120) because each step's (n_chunks, ...) state then stays in cache.
    """
    return max(1, min(length, math.ceil(1.25 * math.sqrt(length))))


def _to_steps(x: Tensor, groups: int, chunk: int, n_chunks: int) -> Tensor:
    """(batch, G*K, L) or (batch, G, K, L) -> (T, n_chunks, batch, G, K), zero-padding L to n_chunks * T."""
    batch, length = x.shape[0], x.shape[-1]
    rows = x.reshape(-1, length)
    time_major = rows.new_empty(n_chunks * chunk, rows.shape[0])
    # a plain 2-D transpose first: torch copies those cache-blocked, unlike a general 5-D permutation
    time_major[:length].copy_(rows.t())
    time_major[length:].zero_()
    return time_major.view(n_chunks, chunk, batch, groups, -1).transpose(0, 1).contiguous()


def _from_steps(x: Tensor, length: int) -> Tensor:
    """(T, n_chunks, batch, G, K) -> (batch, G*K, length), the inverse of :func:`_to_steps`."""
    chunk, n_chunks, batch, groups, width = x.shape
    time_major = x.transpose(0, 1).reshape(n_chunks * chunk, batch * groups * width)[:length]
    return time_major.t().contiguous().view(batch, groups * width, length)


def _decay_into(out: Tensor, delta: Tensor, A: Tensor) -> Tensor:
    """out <- exp(delta[..., None] * A); delta (..., G, K), A (G, K, N)."""
    torch.mul(delta.unsqueeze(-1), A, out=out)
    return out.exp_()


class _ChunkedScan(torch.autograd.Function):
    """The bare recurrence (no D, z, bias, softplus) with a hand-written chunked backward.

    forward(u, delta, A, B, C, chunk) with u, delta (batch, dim, L), A (dim, N), B, C (batch, G, N, L), all in
    one dtype -> y (batch, dim, L) = sum_n C_t h_t, and the last state (batch, dim, N).
    """

    @staticmethod
    def forward(ctx, u, delta, A, B, C, chunk):
        batch, dim, length = u.shape
        groups, d_state = B.shape[1], A.shape[1]
        n_chunks = -(-length // chunk)
        A_g = A.reshape(groups, dim // groups, d_state)
        delta_s = _to_steps(delta, groups, chunk, n_chunks)
        drive_s = _to_steps(delta * u, groups, chunk, n_chunks)
        B_s = _to_steps(B, groups, chunk, n_chunks)
        C_s = _to_steps(C, groups, chunk, n_chunks)

        state_shape = (n_chunks, batch, groups, dim // groups, d_state)
        state = u.new_empty(state_shape)
        decay = u.new_empty(state_shape)
        starts = u.new_zeros(state_shape)
        if n_chunks > 1:  # the last chunk's end state comes out of step 3
            # 1. chunk-local end states from a zero start
            early = slice(0, n_chunks - 1)
            local, local_decay = state[early], decay[early]
            torch.mul(drive_s[0, early].unsqueeze(-1), B_s[0, early].unsqueeze(-2), out=local)
            for j in range(1, chunk):
                local.mul_(_decay_into(local_decay, delta_s[j, early], A_g))
                local.addcmul_(drive_s[j, early].unsqueeze(-1), B_s[j, early].unsqueeze(-2))
            # 2. true start state of every chunk
            _decay_into(local_decay, delta_s[:, early].sum(0), A_g)
            for c in range(1, n_chunks):
                torch.addcmul(local[c - 1], local_decay[c - 1], starts[c - 1], out=starts[c])
        # 3. rescan from the true starts and read out y
        state.copy_(starts)
        y_s = u.new_empty((chunk,) + state_shape[:-1] + (1,))
        for j in range(chunk):
            state.mul_(_decay_into(decay, delta_s[j], A_g))
            state.addcmul_(drive_s[j].unsqueeze(-1), B_s[j].unsqueeze(-2))
            torch.matmul(state, C_s[j].unsqueeze(-1), out=y_s[j])

        ctx.save_for_backward(u, delta, A, delta_s, drive_s, B_s, C_s, starts)
        ctx.set_materialize_grads(False)
        last_state = state[n_chunks - 1].reshape(batch, dim, d_state).clone()
        return _from_steps(y_s.squeeze(-1), length), last_state

    @staticmethod
    @torch.autograd.function.once_differentiable
    def backward(ctx, grad_y, grad_last):
        u, delta, A, delta_s, drive_s, B_s, C_s, starts = ctx.saved_tensors
        batch, dim, length = u.shape
        chunk, n_chunks, _, groups, width = delta_s.shape
        d_state = A.shape[1]
        A_g = A.reshape(groups, width, d_state)
        state_shape = (n_chunks, batch, groups, width, d_state)
        if grad_y is None:
            grad_y = u.new_zeros(batch, dim, length)
        grad_s = _to_steps(grad_y.to(u.dtype), groups, chunk, n_chunks)

        # The adjoint rho_t = dLoss/dh_{t-1} through the recurrence, i.e. exp(delta_t A) * lambda_t with
        # lambda_t = dLoss/dh_t = rho_{t+1} + grad_y_t * C_t.
        ends = u.new_empty(state_shape)
        if grad_last is None:
            ends[n_chunks - 1].zero_()
        else:
            ends[n_chunks - 1].copy_(grad_last.to(u.dtype).reshape(state_shape[1:]))
        if n_chunks > 1:  # nothing flows out of the first chunk's start
            # 1. chunk-local adjoint at each chunk start from a zero end
            late = slice(1, n_chunks)
            carry = u.new_zeros((n_chunks - 1,) + state_shape[1:])
            decay = torch.empty_like(carry)
            for j in reversed(range(chunk)):
                carry.addcmul_(grad_s[j, late].unsqueeze(-1), C_s[j, late].unsqueeze(-2))
                carry.mul_(_decay_into(decay, delta_s[j, late], A_g))
            # 2. true adjoint entering the end of every chunk
            _decay_into(decay, delta_s[:, late].sum(0), A_g)
            for c in reversed(range(1, n_chunks)):
                torch.addcmul(carry[c - 1], decay[c - 1], ends[c], out=ends[c - 1])
            del carry, decay

        grad_A = A_g.new_zeros(A_g.shape)
        per_chunk = 2 * (chunk + 1) * batch * dim * d_state
        budget = _BACKWARD_BUFFER_ELEMENTS if u.device.type == "cpu" else _BACKWARD_BUFFER_ELEMENTS_ACCELERATOR
        group_size = max(1, min(n_chunks, budget // per_chunk))
        # two (T + 1, group, ...) work buffers, allocated once: fresh allocations per group cost page faults
        work = u.new_empty(per_chunk * group_size)
        parts = []
        for first in range(0, n_chunks, group_size):
            part = slice(first, min(first + group_size, n_chunks))
            parts.append(_backward_chunk_group(
                A_g, delta_s[:, part], drive_s[:, part], B_s[:, part], C_s[:, part], grad_s[:, part],
                starts[part], ends[part], grad_A, work,
            ))
        grad_delta_s, grad_drive_s, grad_B_s, grad_C_s = (
            group[0] if len(parts) == 1 else torch.cat(group, dim=1) for group in zip(*parts)
        )

        grad_drive = _from_steps(grad_drive_s, length)
        grad_u = grad_drive * delta
        grad_delta = _from_steps(grad_delta_s, length) + grad_drive * u
        grad_B = _from_steps(grad_B_s, length).reshape(batch, groups, d_state, length)
        grad_C = _from_steps(grad_C_s, length).reshape(batch, groups, d_state, length)
        return grad_u, grad_delta, grad_A.reshape(dim, d_state), grad_B, grad_C, None


def _backward_chunk_group(A_g, delta_s, drive_s, B_s, C_s, grad_s, starts, ends, grad_A, work):
    """Step gradients of a group of chunks: (grad_delta_s, grad_drive_s, grad_B_s, grad_C_s); grad_A accumulates.

    Inputs are the step-major slices of the group; ``starts`` and ``ends`` (chunks, batch, G, K, N) are the state
    entering each chunk and the adjoint entering its end. grad_delta_s holds only the part through exp(delta A);
    grad_drive_s is dLoss/d(delta * u). ``work`` is a flat buffer of at least 2 (T + 1) starts.numel() elements.
    """
    chunk = delta_s.shape[0]
    # states[j] = h_{j-1} (states[0] the chunk start); factors[j] = exp(delta_j A), later rho_j = dLoss/dh_{j-1}
    buffer_shape = (chunk + 1,) + starts.shape
    states, factors = work[: 2 * math.prod(buffer_shape)].view((2,) + buffer_shape).unbind(0)
    states[0].copy_(starts)
    for j in range(chunk):
        _decay_into(factors[j], delta_s[j], A_g)
        torch.mul(states[j], factors[j], out=states[j + 1])
        states[j + 1].addcmul_(drive_s[j].unsqueeze(-1), B_s[j].unsqueeze(-2))
    # dLoss/dC_j = sum_k grad_y_j[k] h_j[k]
    grad_C_s = torch.matmul(grad_s.unsqueeze(-2), states[1:]).squeeze(-2)

    factors[chunk].copy_(ends)
    adjoint = torch.empty_like(starts)
    for j in reversed(range(chunk)):
        torch.addcmul(factors[j + 1], grad_s[j].unsqueeze(-1), C_s[j].unsqueeze(-2), out=adjoint)
        factors[j].mul_(adjoint)
    rho_next = factors[1:]
    # lambda_j = rho_{j+1} + grad_y_j C_j, expanded so that no (time, state) buffer of lambda is needed
    grad_B_s = torch.matmul(drive_s.unsqueeze(-2), rho_next).squeeze(-2)
    grad_B_s.addcmul_(C_s, (grad_s * drive_s).sum(-1, keepdim=True))
    grad_drive_s = torch.matmul(rho_next, B_s.unsqueeze(-1)).squeeze(-1)
    grad_drive_s.addcmul_(grad_s, (C_s * B_s).sum(-1, keepdim=True))
    # through the decay: dLoss/d(delta_j A) = rho_j * h_{j-1}
    through_decay = states[:chunk].mul_(factors[:chunk])
    scratch = factors[:chunk]
    torch.mul(through_decay, delta_s.unsqueeze(-1), out=scratch)
    grad_A.add_(scratch.sum(dim=(0, 1, 2)))
    torch.mul(through_decay, A_g, out=scratch)
    return scratch.sum(dim=-1), grad_drive_s, grad_B_s, grad_C_s


def selective_scan_chunked(
    u: Tensor,
    delta: Tensor,
    A: Tensor,
    B: Tensor,
    C: Tensor,
    D: Optional[Tensor] = None,
    z: Optional[Tensor] = None,
    delta_bias: Optional[Tensor] = None,
    delta_softplus: bool = False,
    return_last_state: bool = False,
    *,
    chunk_length: Optional[int] = None,
) -> ScanOutput:
    """The chunked pure-PyTorch backend; same contract as :func:`selective_scan_reference`.

    ``chunk_length`` overrides T (default :func:`default_chunk_length`); any T gives the same result up to
    rounding.
    """
    _check_inputs(u, delta, A, B, C, D, z, delta_bias)
    dtype = _compute_dtype(u, delta, A, B, C, D, z, delta_bias)
    batch, dim, length = u.shape
    u_c = u.to(dtype)
    if length == 0:
        y = _finish(u_c.new_zeros(batch, dim, 0), u_c, D, z, u.dtype)
        return (y, u_c.new_zeros(batch, dim, A.shape[1])) if return_last_state else y
    chunk = default_chunk_length(length) if chunk_length is None else int(chunk_length)
    if chunk < 1:
        raise ValueError(f"selective_scan: chunk_length must be positive, got {chunk_length}")
    chunk = min(chunk, length)
    delta_c = _effective_delta(delta, delta_bias, delta_softplus, dtype)
    groups = _shared_groups(B, C)
    B_c = _grouped(B.to(dtype), groups)
    C_c = _grouped(C.to(dtype), groups)
    y, last_state = _ChunkedScan.apply(u_c, delta_c, A.to(dtype), B_c, C_c, chunk)
    y = _finish(y, u_c, D, z, u.dtype)
    return (y, last_state) if return_last_state else y


def _shared_groups(B: Tensor, C: Tensor) -> int:
    """The group count both B and C can be expanded to (the lcm of theirs; it divides dim as both do)."""
    groups_b = B.shape[1] if B.dim() == 4 else 1
    groups_c = C.shape[1] if C.dim() == 4 else 1
    return groups_b * groups_c // math.gcd(groups_b, groups_c)


# --------------------------------------------------------------------------------------------------------------------
# cpu backend: the fused C++ kernel
# --------------------------------------------------------------------------------------------------------------------
#
# One pass over L per channel with its N states in registers, delta's bias and softplus, the D skip and the silu(z)
# gate fused in (csrc/selective_scan_cpu.cpp), called as the operator mvsmamba::selective_scan_forward
# (cpu_kernel/ops.py). For the backward the forward keeps the state entering every chunk of 64 steps; the backward
# rescans one chunk at a time from there and walks it back, so memory is (batch, dim, L / chunk, N) instead of
# (batch, dim, L, N).

def _kernel_applies(u: Tensor, A: Tensor, dtype: torch.dtype) -> bool:
    """True when the C++ kernel can run these arguments (CPU, float32/64 compute, N within its buffers)."""
    return (u.device.type == "cpu" and dtype in kernel_ops.DTYPES and A.shape[1] <= kernel_ops.MAX_STATE
            and cpu_kernel.available())


def selective_scan_cpu(
    u: Tensor,
    delta: Tensor,
    A: Tensor,
    B: Tensor,
    C: Tensor,
    D: Optional[Tensor] = None,
    z: Optional[Tensor] = None,
    delta_bias: Optional[Tensor] = None,
    delta_softplus: bool = False,
    return_last_state: bool = False,
) -> ScanOutput:
    """The fused C++ CPU backend; same contract as :func:`selective_scan_reference`.

    Falls back to :func:`selective_scan_chunked` where the kernel does not apply: no compiler, tensors on another
    device, more than 256 states, or an empty sequence.
    """
    _check_inputs(u, delta, A, B, C, D, z, delta_bias)
    dtype = _compute_dtype(u, delta, A, B, C, D, z, delta_bias)
    if u.shape[-1] == 0 or not _kernel_applies(u, A, dtype):
        return selective_scan_chunked(u, delta, A, B, C, D, z, delta_bias, delta_softplus, return_last_state)

    return _fused(kernel_ops.selective_scan, dtype, u, delta, A, B, C, D, z, delta_bias, delta_softplus,
                  return_last_state)


def _fused(kernel, dtype: torch.dtype, u, delta, A, B, C, D, z, delta_bias, delta_softplus, return_last_state,
           *options) -> ScanOutput:
    """A fused kernel's call: every argument contiguous in the compute dtype, B and C (batch, G, N, L) with one
    group count; y back in u's dtype. ``options`` follow ``delta_softplus``."""
    def ready(x: Optional[Tensor]) -> Optional[Tensor]:
        return None if x is None else x.to(dtype).contiguous()

    groups = _shared_groups(B, C)
    y, last_state = kernel(ready(u), ready(delta), ready(A), ready(_grouped(B, groups)), ready(_grouped(C, groups)),
                           ready(D), ready(z), ready(delta_bias), delta_softplus, *options)
    y = y.to(u.dtype)
    return (y, last_state) if return_last_state else y


# --------------------------------------------------------------------------------------------------------------------
# triton backend
# --------------------------------------------------------------------------------------------------------------------
#
# The chunked algorithm as Triton programs, everything fused (bias, softplus, D, the silu(z) gate; the backward's
# gradients of all eight inputs): chunks of 16 steps scanned in parallel, the state carried across chunks by one
# pass, (batch, dim, L / 16, N) kept for the backward (triton_kernel/kernels.py).


def selective_scan_triton(
    u: Tensor,
    delta: Tensor,
    A: Tensor,
    B: Tensor,
    C: Tensor,
    D: Optional[Tensor] = None,
    z: Optional[Tensor] = None,
    delta_bias: Optional[Tensor] = None,
    delta_softplus: bool = False,
    return_last_state: bool = False,
    *,
    chunk_length: Optional[int] = None,
    rows: int = 0,
) -> ScanOutput:
    """The Triton backend; same contract as :func:`selective_scan_reference`.

    CUDA tensors run compiled programs; CPU tensors run them in Triton's interpreter where this process has no
    CUDA device (slow: for tests), else they are refused. ``chunk_length`` (a power of two, default 16) and ``rows``
    (rows of a program, 0: chosen) change only the tiling, never the result beyond rounding. An empty sequence or
    more than 256 states go to :func:`selective_scan_chunked`.
    """
    if triton_kernel.load() is None:
        raise RuntimeError(f"selective_scan: backend 'triton' needs Triton ({triton_kernel.unavailable_reason()}); "
                           "use backend 'chunked' or 'auto'")
    from mvsmamba.ssm.triton_kernel import ops as triton_ops  # here: its operators register only where Triton is

    _check_inputs(u, delta, A, B, C, D, z, delta_bias)
    dtype = _compute_dtype(u, delta, A, B, C, D, z, delta_bias)
    if u.shape[-1] == 0 or A.shape[1] > triton_ops.MAX_STATE:
        return selective_scan_chunked(u, delta, A, B, C, D, z, delta_bias, delta_softplus, return_last_state)

    chunk = triton_ops.DEFAULT_CHUNK if chunk_length is None else int(chunk_length)
    return _fused(triton_ops.selective_scan, dtype, u, delta, A, B, C, D, z, delta_bias, delta_softplus,
                  return_last_state, chunk, rows)


# --------------------------------------------------------------------------------------------------------------------
# dispatch
# --------------------------------------------------------------------------------------------------------------------


# the input dtypes mamba-ssm's kernel is compiled for; "auto" sends float64 to the chunked backend
_CUDA_KERNEL_DTYPES = (torch.float32, torch.float16, torch.bfloat16)


def _scan_cuda(u, delta, A, B, C, D, z, delta_bias, delta_softplus, return_last_state) -> ScanOutput:
    kernel = _external.cuda_selective_scan()
    if kernel is None:
        raise RuntimeError(
            "selective_scan: backend 'cuda' needs the mamba-ssm package "
            f"({_external.cuda_unavailable_reason()}); use backend 'chunked' or 'auto'"
        )
    if not u.is_cuda:
        raise ValueError("selective_scan: backend 'cuda' needs CUDA tensors, got u on " + str(u.device))
    _check_inputs(u, delta, A, B, C, D, z, delta_bias)
    return kernel(u, delta, A, B, C, D, z, delta_bias, delta_softplus, return_last_state)


def selective_scan(
    u: Tensor,
    delta: Tensor,
    A: Tensor,
    B: Tensor,
    C: Tensor,
    D: Optional[Tensor] = None,
    z: Optional[Tensor] = None,
    delta_bias: Optional[Tensor] = None,
    delta_softplus: bool = False,
    return_last_state: bool = False,
    *,
    backend: str = "auto",
) -> ScanOutput:
    """Selective scan with mamba-ssm's ``selective_scan_fn`` signature, layout and semantics (module docstring).

    Returns y (batch, dim, L) in u's dtype, or (y, last_state (batch, dim, N)) with ``return_last_state``.
    ``backend`` is one of :data:`BACKENDS`; "auto" uses mamba-ssm's kernel for CUDA tensors of a dtype it
    supports when mamba-ssm imports, else the Triton programs, else "chunked"; "cpu" (which itself falls back to
    "chunked" where its kernel does not apply) for CPU tensors; ``MVSMAMBA_SCAN_BACKEND`` overrides it.
    """
    if backend == "auto":
        backend = _auto_backend(u)
    scan = _BACKEND_FUNCTIONS.get(backend)
    if scan is None:
        raise ValueError(f"selective_scan: unknown backend {backend!r}; valid backends are {', '.join(BACKENDS)}")
    return scan(u, delta, A, B, C, D, z, delta_bias, delta_softplus, return_last_state)


def _auto_backend(u) -> str:
    if not isinstance(u, Tensor):
        return "chunked"
    return _auto_choice(u.device.type, u.dtype)


def _auto_choice(device_type: str, dtype: torch.dtype) -> str:
    """The backend "auto" takes for tensors of this device type and dtype; logged the first time."""
    forced = os.environ.get(FORCE_BACKEND_VARIABLE, "").strip()
    if forced:
        if forced not in _BACKEND_FUNCTIONS:
            raise ValueError(f"{FORCE_BACKEND_VARIABLE}={forced!r} is no scan backend; valid backends are "
                             f"{', '.join(_BACKEND_FUNCTIONS)}")
        choice, why = forced, f"{FORCE_BACKEND_VARIABLE} asks for it"
    elif device_type == "cuda":
        choice, why = _auto_cuda(dtype)
    elif device_type == "cpu":
        choice, why = "cpu", "CPU tensors (the C++ kernel, or chunked without a compiler)"
    else:
        choice, why = "chunked", f"{device_type} tensors"
    if (device_type, choice) not in _LOGGED_CHOICES:
        _LOGGED_CHOICES.add((device_type, choice))
        _log.info("selective scan: backend 'auto' takes %r for %s tensors: %s", choice, device_type, why)
    return choice


def _auto_cuda(dtype: torch.dtype) -> tuple[str, str]:
    if dtype in _CUDA_KERNEL_DTYPES and _external.cuda_selective_scan() is not None:
        return "cuda", "mamba-ssm is installed"
    missing = ("mamba-ssm has no float64 kernel" if _external.cuda_selective_scan() is not None
               else f"no mamba-ssm ({_external.cuda_unavailable_reason()})")
    if triton_kernel.available() and not triton_kernel.interpreted():
        return "triton", missing
    return "chunked", f"{missing}; no compiled Triton ({triton_kernel.unavailable_reason() or 'interpreter mode'})"


_LOGGED_CHOICES: set[tuple[str, str]] = set()


def auto_backend_choices() -> dict[str, Optional[str]]:
    """What "auto" takes here, for the run's record: {"cpu": ..., "cuda": ... (None without a CUDA device),
    "forced": the value of MVSMAMBA_SCAN_BACKEND or None}."""
    return {"cpu": _auto_choice("cpu", torch.float32),
            "cuda": _auto_choice("cuda", torch.float32) if torch.cuda.is_available() else None,
            "forced": os.environ.get(FORCE_BACKEND_VARIABLE, "").strip() or None}


_BACKEND_FUNCTIONS = {
    "reference": selective_scan_reference,
    "chunked": selective_scan_chunked,
    "cpu": selective_scan_cpu,
    "triton": selective_scan_triton,
    "cuda": _scan_cuda,
}
