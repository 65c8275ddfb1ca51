"""The Triton programs of the selective scan; imported by :mod:`mvsmamba.ssm.triton_kernel` alone, which decides
whether Triton compiles them for the GPU or interprets them (``TRITON_INTERPRET=1``, NumPy on the CPU).

Layout (all contiguous, one compute dtype, float32 or float64): u, delta, z, y (batch, dim, L); A (dim, N);
B, C (batch, G, N, L), channel d reading group d // (dim // G); D, delta_bias (dim,). L is cut into n_chunks chunks
of T steps; a program scans ``ROWS`` (channel, chunk) pairs side by side, row r = d * n_chunks + c, each row's N
states a row of a (ROWS, BLOCK_N) tile, so that one program step advances ROWS chunks by one time step. Per-chunk
buffers ``starts`` (batch, dim, n_chunks, N) and ``dsum`` (batch, dim, n_chunks) are the only memory beyond the
inputs and outputs: the state entering every chunk, and the sum of the chunk's (effective) delta.

The passes, forward: ``chunk_ends`` (every chunk from a zero state: its end state into ``starts``, its delta sum),
``carry`` (one program per channel block walks the chunks: the true start of each, in place), ``chunk_outputs``
(every chunk from its true start: y with D and the silu(z) gate, and the last state). Backward, on the adjoint
rho_t = dLoss/dh_{t-1}: ``chunk_adjoints`` (every chunk from a zero adjoint at its end: rho at its start),
``carry_back`` (the true adjoint entering every chunk's end), ``chunk_grads`` (every chunk rescanned from its start,
its T states kept in a (T, ROWS, BLOCK_N) tile, then walked back: every gradient). Every factor is exp(delta * A) of
one step or of one chunk's delta sum, as in the chunked PyTorch backend.
"""
from __future__ import annotations

import triton
import triton.language as tl


@triton.jit
def _softplus(x):
    # torch's threshold: x itself above 20
    return tl.where(x > 20.0, x, tl.log(1.0 + tl.exp(tl.minimum(x, 20.0))))


@triton.jit
def _sigmoid(x):
    return 1.0 / (1.0 + tl.exp(-x))


@triton.jit
def _rows(dim, n_chunks, per_group, ROWS: tl.constexpr, BLOCK_N: tl.constexpr, N):
    """The program's rows, chunk-major (row = chunk * dim + channel): (the per-chunk index (channel, chunk) of
    each row, channel, chunk, group, valid row, state index, valid state)."""
    row = tl.program_id(0) * ROWS + tl.arange(0, ROWS)
    row_ok = row < dim * n_chunks
    row = tl.where(row_ok, row, 0)
    channel = row % dim
    chunk = row // dim
    state = tl.arange(0, BLOCK_N)
    return channel * n_chunks + chunk, channel, chunk, channel // per_group, row_ok, state, state < N


@triton.jit
def _step(u_ptr, delta_ptr, bias_ptr, b, dim, L, N, G, channel, chunk, group, row_ok, n, n_ok, j,
          T: tl.constexpr, HAS_BIAS: tl.constexpr, SOFTPLUS: tl.constexpr):
    """Step j of the program's rows: the offset of (b, channel, t) in (batch, dim, L), whether t is in the sequence,
    the raw delta + bias, the effective delta (0 where t is padding, so that the state stays), u, and the offsets
    and mask of B_t, C_t in (batch, G, N, L)."""
    t = chunk * T + j
    valid = row_ok & (t < L)
    at = (b * dim + channel) * L + t
    raw = tl.load(delta_ptr + at, mask=valid, other=0.0)
    if HAS_BIAS:
        raw += tl.load(bias_ptr + channel, mask=valid, other=0.0)
    delta = raw
    if SOFTPLUS:
        delta = _softplus(raw)
    u = tl.load(u_ptr + at, mask=valid, other=0.0)
    bc_at = ((b * G + group[:, None]) * N + n[None, :]) * L + t[:, None]
    return at, valid, raw, tl.where(valid, delta, 0.0), u, bc_at, valid[:, None] & n_ok[None, :]


@triton.jit
def chunk_ends(u_ptr, delta_ptr, A_ptr, B_ptr, bias_ptr, starts_ptr, dsum_ptr,
               dim, L, N, G, n_chunks, per_group,
               T: tl.constexpr, ROWS: tl.constexpr, BLOCK_N: tl.constexpr,
               HAS_BIAS: tl.constexpr, SOFTPLUS: tl.constexpr):
    b = tl.program_id(1)
    row, channel, chunk, group, row_ok, n, n_ok = _rows(dim, n_chunks, per_group, ROWS, BLOCK_N, N)
    tile_ok = row_ok[:, None] & n_ok[None, :]
    A = tl.load(A_ptr + channel[:, None] * N + n[None, :], mask=tile_ok, other=0.0)
    h = tl.zeros((ROWS, BLOCK_N), dtype=u_ptr.dtype.element_ty)
    total = tl.zeros((ROWS,), dtype=u_ptr.dtype.element_ty)
    for j in range(T):
        at, valid, _, delta, u, bc_at, bc_ok = _step(u_ptr, delta_ptr, bias_ptr, b, dim, L, N, G, channel, chunk,
                                                     group, row_ok, n, n_ok, j, T, HAS_BIAS, SOFTPLUS)
        Bt = tl.load(B_ptr + bc_at, mask=bc_ok, other=0.0)
        h = tl.exp(delta[:, None] * A) * h + (delta * u)[:, None] * Bt
        total += delta
    tl.store(starts_ptr + (b * dim * n_chunks + row[:, None]) * N + n[None, :], h, mask=tile_ok)
    tl.store(dsum_ptr + b * dim * n_chunks + row, total, mask=row_ok)


@triton.jit
def carry(A_ptr, starts_ptr, dsum_ptr, dim, N, n_chunks,
          CHANNELS: tl.constexpr, BLOCK_N: tl.constexpr):
    """starts[c] <- the true state entering chunk c, from the chunk-local end states starts[c] holds."""
    b = tl.program_id(1)
    channel = tl.program_id(0) * CHANNELS + tl.arange(0, CHANNELS)
    n = tl.arange(0, BLOCK_N)
    ok = (channel < dim)[:, None] & (n < N)[None, :]
    A = tl.load(A_ptr + channel[:, None] * N + n[None, :], mask=ok, other=0.0)
    state = tl.zeros((CHANNELS, BLOCK_N), dtype=A_ptr.dtype.element_ty)
    for c in range(n_chunks):
        row = (b * dim + channel) * n_chunks + c
        at = row[:, None] * N + n[None, :]
        local_end = tl.load(starts_ptr + at, mask=ok, other=0.0)
        tl.store(starts_ptr + at, state, mask=ok)
        total = tl.load(dsum_ptr + row, mask=channel < dim, other=0.0)
        state = tl.exp(total[:, None] * A) * state + local_end


@triton.jit
def chunk_outputs(u_ptr, delta_ptr, A_ptr, B_ptr, C_ptr, D_ptr, z_ptr, bias_ptr, starts_ptr, y_ptr, last_ptr,
                  dim, L, N, G, n_chunks, per_group,
                  T: tl.constexpr, ROWS: tl.constexpr, BLOCK_N: tl.constexpr, HAS_D: tl.constexpr,
                  HAS_Z: tl.constexpr, HAS_BIAS: tl.constexpr, SOFTPLUS: tl.constexpr):
    b = tl.program_id(1)
    row, channel, chunk, group, row_ok, n, n_ok = _rows(dim, n_chunks, per_group, ROWS, BLOCK_N, N)
    tile_ok = row_ok[:, None] & n_ok[None, :]
    A = tl.load(A_ptr + channel[:, None] * N + n[None, :], mask=tile_ok, other=0.0)
    h = tl.load(starts_ptr + (b * dim * n_chunks + row[:, None]) * N + n[None, :], mask=tile_ok, other=0.0)
    if HAS_D:
        D = tl.load(D_ptr + channel, mask=row_ok, other=0.0)
    for j in range(T):
        at, valid, _, delta, u, bc_at, bc_ok = _step(u_ptr, delta_ptr, bias_ptr, b, dim, L, N, G, channel, chunk,
                                                     group, row_ok, n, n_ok, j, T, HAS_BIAS, SOFTPLUS)
        Bt = tl.load(B_ptr + bc_at, mask=bc_ok, other=0.0)
        Ct = tl.load(C_ptr + bc_at, mask=bc_ok, other=0.0)
        h = tl.exp(delta[:, None] * A) * h + (delta * u)[:, None] * Bt
        y = tl.sum(h * Ct, axis=1)
        if HAS_D:
            y += D * u
        if HAS_Z:
            z = tl.load(z_ptr + at, mask=valid, other=0.0)
            y *= z * _sigmoid(z)
        tl.store(y_ptr + at, y, mask=valid)
    # padding steps leave the state as it is: after T steps the last chunk holds h_{L-1}
    last = row_ok & (chunk == n_chunks - 1)
    tl.store(last_ptr + (b * dim + channel[:, None]) * N + n[None, :], h, mask=last[:, None] & n_ok[None, :])


@triton.jit
def chunk_adjoints(u_ptr, delta_ptr, A_ptr, C_ptr, z_ptr, bias_ptr, grad_y_ptr, adjoint_ptr,
                   dim, L, N, G, n_chunks, per_group,
                   T: tl.constexpr, ROWS: tl.constexpr, BLOCK_N: tl.constexpr,
                   HAS_Z: tl.constexpr, HAS_BIAS: tl.constexpr, SOFTPLUS: tl.constexpr):
    """rho at every chunk's start from a zero adjoint at its end: rho_t = exp(delta_t A) (rho_{t+1} + gy_t C_t)."""
    b = tl.program_id(1)
    row, channel, chunk, group, row_ok, n, n_ok = _rows(dim, n_chunks, per_group, ROWS, BLOCK_N, N)
    tile_ok = row_ok[:, None] & n_ok[None, :]
    A = tl.load(A_ptr + channel[:, None] * N + n[None, :], mask=tile_ok, other=0.0)
    rho = tl.zeros((ROWS, BLOCK_N), dtype=u_ptr.dtype.element_ty)
    for jj in range(T):
        at, valid, _, delta, _, bc_at, bc_ok = _step(u_ptr, delta_ptr, bias_ptr, b, dim, L, N, G, channel, chunk,
                                                     group, row_ok, n, n_ok, T - 1 - jj, T, HAS_BIAS, SOFTPLUS)
        grad = tl.load(grad_y_ptr + at, mask=valid, other=0.0)
        if HAS_Z:
            z = tl.load(z_ptr + at, mask=valid, other=0.0)
            grad *= z * _sigmoid(z)
        Ct = tl.load(C_ptr + bc_at, mask=bc_ok, other=0.0)
        rho = tl.exp(delta[:, None] * A) * (rho + grad[:, None] * Ct)
    tl.store(adjoint_ptr + (b * dim * n_chunks + row[:, None]) * N + n[None, :], rho, mask=tile_ok)


@triton.jit
def carry_back(A_ptr, adjoint_ptr, dsum_ptr, grad_last_ptr, dim, N, n_chunks,
               CHANNELS: tl.constexpr, BLOCK_N: tl.constexpr, HAS_GRAD_LAST: tl.constexpr):
    """adjoint[c] <- rho entering chunk c's end (grad_last for the last), from the chunk-local rho at the starts."""
    b = tl.program_id(1)
    channel = tl.program_id(0) * CHANNELS + tl.arange(0, CHANNELS)
    n = tl.arange(0, BLOCK_N)
    ok = (channel < dim)[:, None] & (n < N)[None, :]
    A = tl.load(A_ptr + channel[:, None] * N + n[None, :], mask=ok, other=0.0)
    if HAS_GRAD_LAST:
        rho = tl.load(grad_last_ptr + (b * dim + channel[:, None]) * N + n[None, :], mask=ok, other=0.0)
    else:
        rho = tl.zeros((CHANNELS, BLOCK_N), dtype=A_ptr.dtype.element_ty)
    for cc in range(n_chunks):
        row = (b * dim + channel) * n_chunks + (n_chunks - 1 - cc)
        at = row[:, None] * N + n[None, :]
        local_start = tl.load(adjoint_ptr + at, mask=ok, other=0.0)
        tl.store(adjoint_ptr + at, rho, mask=ok)
        total = tl.load(dsum_ptr + row, mask=channel < dim, other=0.0)
        rho = local_start + tl.exp(total[:, None] * A) * rho


@triton.jit
def chunk_grads(u_ptr, delta_ptr, A_ptr, B_ptr, C_ptr, D_ptr, z_ptr, bias_ptr, starts_ptr, adjoint_ptr, grad_y_ptr,
                grad_u_ptr, grad_delta_ptr, grad_A_ptr, grad_B_ptr, grad_C_ptr, grad_D_ptr, grad_z_ptr, grad_bias_ptr,
                dim, L, N, G, n_chunks, per_group,
                T: tl.constexpr, ROWS: tl.constexpr, BLOCK_N: tl.constexpr, HAS_D: tl.constexpr,
                HAS_Z: tl.constexpr, HAS_BIAS: tl.constexpr, SOFTPLUS: tl.constexpr, ONE_GROUP: tl.constexpr):
    """Every gradient of one block of chunks. grad_A, grad_B, grad_C, grad_D, grad_bias accumulate (atomic adds
    over channels, chunks and the batch); the others are written. ``ONE_GROUP``: ROWS divides dim // G, so that the
    program's rows are channels of one group in one chunk."""
    b = tl.program_id(1)
    row, channel, chunk, group, row_ok, n, n_ok = _rows(dim, n_chunks, per_group, ROWS, BLOCK_N, N)
    first_chunk = (tl.program_id(0) * ROWS) // dim
    first_group = ((tl.program_id(0) * ROWS) % dim) // per_group
    tile_ok = row_ok[:, None] & n_ok[None, :]
    A = tl.load(A_ptr + channel[:, None] * N + n[None, :], mask=tile_ok, other=0.0)
    state_at = (b * dim * n_chunks + row[:, None]) * N + n[None, :]
    if HAS_D:
        D = tl.load(D_ptr + channel, mask=row_ok, other=0.0)
    # the chunk rescanned from its start: states[j] = h_{j-1}, the state before step j
    step = tl.arange(0, T)[:, None, None]
    states = tl.zeros((T, ROWS, BLOCK_N), dtype=u_ptr.dtype.element_ty)
    h = tl.load(starts_ptr + state_at, mask=tile_ok, other=0.0)
    for j in range(T):
        states = tl.where(step == j, h[None, :, :], states)
        at, valid, _, delta, u, bc_at, bc_ok = _step(u_ptr, delta_ptr, bias_ptr, b, dim, L, N, G, channel, chunk,
                                                     group, row_ok, n, n_ok, j, T, HAS_BIAS, SOFTPLUS)
        Bt = tl.load(B_ptr + bc_at, mask=bc_ok, other=0.0)
        h = tl.exp(delta[:, None] * A) * h + (delta * u)[:, None] * Bt

    rho = tl.load(adjoint_ptr + state_at, mask=tile_ok, other=0.0)
    grad_A = tl.zeros((ROWS, BLOCK_N), dtype=u_ptr.dtype.element_ty)
    grad_D = tl.zeros((ROWS,), dtype=u_ptr.dtype.element_ty)
    grad_bias = tl.zeros((ROWS,), dtype=u_ptr.dtype.element_ty)
    for jj in range(T):
        j = T - 1 - jj
        at, valid, raw, delta, u, bc_at, bc_ok = _step(u_ptr, delta_ptr, bias_ptr, b, dim, L, N, G, channel, chunk,
                                                       group, row_ok, n, n_ok, j, T, HAS_BIAS, SOFTPLUS)
        Bt = tl.load(B_ptr + bc_at, mask=bc_ok, other=0.0)
        Ct = tl.load(C_ptr + bc_at, mask=bc_ok, other=0.0)
        grad_out = tl.load(grad_y_ptr + at, mask=valid, other=0.0)
        previous = tl.sum(tl.where(step == j, states, 0.0), axis=0)
        decay = tl.exp(delta[:, None] * A)
        drive = delta * u
        h = decay * previous + drive[:, None] * Bt
        # the gate: y = out * silu(z), out = sum_n C h + D u
        grad = grad_out
        if HAS_Z:
            z = tl.load(z_ptr + at, mask=valid, other=0.0)
            gate = _sigmoid(z)
            out = tl.sum(h * Ct, axis=1)
            if HAS_D:
                out += D * u
            tl.store(grad_z_ptr + at, grad_out * out * gate * (1.0 + z * (1.0 - gate)), mask=valid)
            grad = grad_out * z * gate
        # lambda = dLoss/dh_j; rho_j = exp(delta_j A) lambda = dLoss/dh_{j-1}
        adjoint = rho + grad[:, None] * Ct
        if ONE_GROUP:
            # every row is a channel of one group in one chunk: sum them here, one atomic add per state
            shared_at = ((b * G + first_group) * N + n) * L + first_chunk * T + j
            shared_ok = n_ok & (first_chunk * T + j < L)
            tl.atomic_add(grad_C_ptr + shared_at, tl.sum(grad[:, None] * h, axis=0), mask=shared_ok)
            tl.atomic_add(grad_B_ptr + shared_at, tl.sum(adjoint * drive[:, None], axis=0), mask=shared_ok)
        else:
            tl.atomic_add(grad_C_ptr + bc_at, grad[:, None] * h, mask=bc_ok)
            tl.atomic_add(grad_B_ptr + bc_at, adjoint * drive[:, None], mask=bc_ok)
        grad_drive = tl.sum(adjoint * Bt, axis=1)
        rho = decay * adjoint
        through_decay = rho * previous
        grad_A += delta[:, None] * through_decay
        grad_delta = grad_drive * u + tl.sum(through_decay * A, axis=1)
        grad_u = grad_drive * delta
        if HAS_D:
            grad_u += grad * D
            grad_D += tl.where(valid, grad * u, 0.0)
        if SOFTPLUS:
            grad_delta *= _sigmoid(raw)
        grad_delta = tl.where(valid, grad_delta, 0.0)
        grad_bias += grad_delta
        tl.store(grad_u_ptr + at, grad_u, mask=valid)
        tl.store(grad_delta_ptr + at, grad_delta, mask=valid)
    tl.atomic_add(grad_A_ptr + channel[:, None] * N + n[None, :], grad_A, mask=tile_ok)
    if HAS_D:
        tl.atomic_add(grad_D_ptr + channel, grad_D, mask=row_ok)
    if HAS_BIAS:
        tl.atomic_add(grad_bias_ptr + channel, grad_bias, mask=row_ok)
