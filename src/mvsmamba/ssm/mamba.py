"""Pure-PyTorch Mamba mixer, RMSNorm and pre-norm residual block.

:class:`Mamba` is a re-implementation of the reference (non-fused) path of ``mamba_ssm.modules.mamba_simple.Mamba``
with the same parameter names, shapes and initialisation, so state dicts move between the two unchanged.
"""
from __future__ import annotations

import math
from typing import Union

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from mvsmamba.ssm.conv_backends import causal_conv1d
from mvsmamba.ssm.scan_backends import BACKENDS, selective_scan

__all__ = ["Mamba", "MambaBlock", "RMSNorm", "parallel_blocks", "rescale_prenorm_residual_"]


class Mamba(nn.Module):
    """Selective SSM mixer: (batch, L, d_model) -> (batch, L, d_model).

    Parameters (d_inner = expand * d_model, dt_rank = ceil(d_model / 16) when "auto"):
    ``in_proj`` (2 d_inner, d_model), ``conv1d`` depthwise (d_inner, 1, d_conv), ``x_proj`` (dt_rank + 2 d_state,
    d_inner), ``dt_proj`` (d_inner, dt_rank) + bias, ``A_log`` (d_inner, d_state), ``D`` (d_inner,),
    ``out_proj`` (d_model, d_inner).
    """

    def __init__(
        self,
        d_model: int,
        d_state: int = 16,
        d_conv: int = 4,
        expand: int = 2,
        dt_rank: Union[int, str] = "auto",
        dt_min: float = 0.001,
        dt_max: float = 0.1,
        dt_init: str = "random",
        dt_scale: float = 1.0,
        dt_init_floor: float = 1e-4,
        conv_bias: bool = True,
        bias: bool = False,
        scan_backend: str = "auto",
        *,
        device=None,
        dtype=None,
    ):
        super().__init__()
        if scan_backend not in BACKENDS:
            raise ValueError(f"Mamba: unknown scan_backend {scan_backend!r}; valid backends are {', '.join(BACKENDS)}")
        if dt_init not in ("random", "constant"):
            raise ValueError(f"Mamba: dt_init must be 'random' or 'constant', got {dt_init!r}")
        factory = {"device": device, "dtype": dtype}
        self.d_model = d_model
        self.d_state = d_state
        self.d_conv = d_conv
        self.expand = expand
        self.d_inner = int(expand * d_model)
        self.dt_rank = math.ceil(d_model / 16) if dt_rank == "auto" else int(dt_rank)
        self.scan_backend = scan_backend

        self.in_proj = nn.Linear(d_model, 2 * self.d_inner, bias=bias, **factory)
        self.conv1d = nn.Conv1d(
            self.d_inner, self.d_inner, d_conv, groups=self.d_inner, padding=d_conv - 1, bias=conv_bias, **factory
        )
        self.x_proj = nn.Linear(self.d_inner, self.dt_rank + 2 * d_state, bias=False, **factory)
        self.dt_proj = nn.Linear(self.dt_rank, self.d_inner, bias=True, **factory)
        self._init_dt_proj(dt_init, dt_scale, dt_min, dt_max, dt_init_floor)

        # S4D-real initialisation: A[:, n] = -(n + 1) for every channel, stored as log(-A)
        a_values = torch.arange(1, d_state + 1, dtype=torch.float32, device=device).repeat(self.d_inner, 1)
        self.A_log = nn.Parameter(torch.log(a_values))
        self.A_log._no_weight_decay = True
        self.D = nn.Parameter(torch.ones(self.d_inner, device=device))
        self.D._no_weight_decay = True
        self.out_proj = nn.Linear(self.d_inner, d_model, bias=bias, **factory)

    def _init_dt_proj(self, dt_init: str, dt_scale: float, dt_min: float, dt_max: float, dt_init_floor: float) -> None:
        """Keep the initial step size softplus(dt_proj(.)) log-uniform in [dt_min, dt_max]."""
        weight_scale = self.dt_rank ** -0.5 * dt_scale
        if dt_init == "constant":
            nn.init.constant_(self.dt_proj.weight, weight_scale)
        else:
            nn.init.uniform_(self.dt_proj.weight, -weight_scale, weight_scale)
        bias = self.dt_proj.bias
        log_dt = torch.rand(self.d_inner, device=bias.device) * (math.log(dt_max) - math.log(dt_min)) + math.log(dt_min)
        dt = torch.exp(log_dt).clamp(min=dt_init_floor)
        # softplus^-1(dt) = log(exp(dt) - 1) = dt + log(1 - exp(-dt)), written to stay accurate for small dt
        inverse_softplus = dt + torch.log(-torch.expm1(-dt))
        with torch.no_grad():
            bias.copy_(inverse_softplus)
        bias._no_reinit = True  # rescale_prenorm_residual_ must not zero it

    def forward(self, hidden_states: Tensor) -> Tensor:
        """hidden_states (batch, L, d_model) -> (batch, L, d_model)."""
        x, z = self.in_proj(hidden_states).transpose(1, 2).chunk(2, dim=1)  # each (batch, d_inner, L)
        x = causal_conv1d(x, self.conv1d.weight, self.conv1d.bias, activation="silu")
        dt, B, C = self.x_proj(x.transpose(1, 2)).split([self.dt_rank, self.d_state, self.d_state], dim=-1)
        delta = F.linear(dt, self.dt_proj.weight).transpose(1, 2)  # (batch, d_inner, L); bias added by the scan
        y = selective_scan(
            x,
            delta,
            -torch.exp(self.A_log.float()),
            B.transpose(1, 2).contiguous(),  # (batch, d_state, L)
            C.transpose(1, 2).contiguous(),
            self.D.float(),
            z=z,
            delta_bias=self.dt_proj.bias.float(),
            delta_softplus=True,
            backend=self.scan_backend,
        )
        return self.out_proj(y.transpose(1, 2))

    def extra_repr(self) -> str:
        return (
            f"d_model={self.d_model}, d_state={self.d_state}, d_conv={self.d_conv}, expand={self.expand}, "
            f"dt_rank={self.dt_rank}, scan_backend={self.scan_backend!r}"
        )


class RMSNorm(nn.Module):
    """y = x / sqrt(mean(x^2, -1) + eps) * weight over the last dimension, computed in float32; (..., dim)."""

    def __init__(self, dim: int, eps: float = 1e-5, *, device=None, dtype=None):
        super().__init__()
        self.eps = eps
        self.weight = nn.Parameter(torch.ones(dim, device=device, dtype=dtype))

    def forward(self, x: Tensor) -> Tensor:
        x_float = x.float()
        normalised = x_float * torch.rsqrt(x_float.pow(2).mean(dim=-1, keepdim=True) + self.eps)
        return (normalised * self.weight.float()).to(x.dtype)

    def extra_repr(self) -> str:
        return f"{self.weight.shape[0]}, eps={self.eps}"


class MambaBlock(nn.Module):
    """Pre-norm residual block ``x + mixer(norm(x))``: (batch, L, dim) -> (batch, L, dim).

    ``norm`` is "rms" (:class:`RMSNorm`) or "layer" (``nn.LayerNorm``); other keyword arguments go to :class:`Mamba`.
    """

    def __init__(self, dim: int, norm: str = "rms", norm_eps: float = 1e-5, **mamba_kwargs):
        super().__init__()
        if norm == "rms":
            self.norm = RMSNorm(dim, eps=norm_eps)
        elif norm == "layer":
            self.norm = nn.LayerNorm(dim, eps=norm_eps)
        else:
            raise ValueError(f"MambaBlock: norm must be 'rms' or 'layer', got {norm!r}")
        self.mixer = Mamba(dim, **mamba_kwargs)

    def forward(self, x: Tensor) -> Tensor:
        return x + self.mixer(self.norm(x))


def rescale_prenorm_residual_(module: nn.Module, n_layer: int) -> nn.Module:
    """Initialise a stack of n_layer pre-norm residual blocks in place, as mamba-ssm's ``_init_weights`` does.

    For every submodule (children first, the order of ``Module.apply``): zero the bias of each ``nn.Linear``
    unless marked ``_no_reinit``; re-draw each parameter named ``out_proj.weight`` relative to its owner (the
    output projection of a Mamba mixer) from kaiming_uniform_(a=sqrt(5)) and divide it by sqrt(n_layer), so the
    residual stream's variance does not grow with depth. Returns ``module``.
    """
    if n_layer < 1:
        raise ValueError(f"rescale_prenorm_residual_: n_layer must be >= 1, got {n_layer}")

    def init_one(submodule: nn.Module) -> None:
        if isinstance(submodule, nn.Linear) and submodule.bias is not None:
            if not getattr(submodule.bias, "_no_reinit", False):
                nn.init.zeros_(submodule.bias)
        for name, parameter in submodule.named_parameters():
            if name == "out_proj.weight":
                nn.init.kaiming_uniform_(parameter, a=math.sqrt(5))
                with torch.no_grad():
                    parameter.div_(math.sqrt(n_layer))

    module.apply(init_one)
    return module


def _stacked_norm(blocks, x: Tensor) -> Tensor:
    """Block k's norm on x[:, k]: x (batch, K, L, dim) -> (batch, K, L, dim).

    RMSNorms with one eps run as one broadcast pass with the same operations as :meth:`RMSNorm.forward` (so the same
    float32 results) instead of K calls and a stack.
    """
    norms = [block.norm for block in blocks]
    if all(isinstance(n, RMSNorm) for n in norms) and len({n.eps for n in norms}) == 1:
        x_float = x.float()
        normalised = x_float * torch.rsqrt(x_float.pow(2).mean(dim=-1, keepdim=True) + norms[0].eps)
        weight = torch.stack([n.weight for n in norms]).float()[None, :, None, :]
        return (normalised * weight).to(x.dtype)
    return torch.stack([norm(x[:, i]) for i, norm in enumerate(norms)], dim=1)


def parallel_blocks(blocks: "list[MambaBlock] | tuple[MambaBlock, ...]", x: Tensor) -> Tensor:
    """Run block k on sequence k, all in one selective scan: x (batch, K, L, dim) -> (batch, K, L, dim).

    Equal to ``torch.stack([blocks[k](x[:, k]) for k in range(K)], 1)`` (blocks may repeat, for shared weights), but
    the K mixers' channels are stacked into one scan with K groups of B and C, and the projections run as batched
    matrix products: one scan call instead of K, which is what small feature maps spend their time on. Every product
    writes the channel-major (batch, K, channels, L) layout that the depth-wise convolution and the scan read, so no
    activation is transposed or copied between them.
    """
    batch, k, length, _ = x.shape
    if len(blocks) != k:
        raise ValueError(f"parallel_blocks: {len(blocks)} blocks for {k} sequences")
    mixers = [block.mixer for block in blocks]
    first = mixers[0]
    inner, rank, state = first.d_inner, first.dt_rank, first.d_state

    def stacked(get) -> Tensor | None:
        values = [get(m) for m in mixers]
        return None if values[0] is None else torch.stack(values)

    def channel_major(weight: Tensor, bias: Tensor | None, tokens: Tensor) -> Tensor:
        """weight (K, out, in) applied to tokens (batch, K, in, L) -> (batch, K, out, L), contiguous."""
        out = torch.matmul(weight, tokens)
        return out if bias is None else out + bias[None, :, :, None]

    normed = _stacked_norm(blocks, x).transpose(-1, -2)  # (batch, K, dim, L), a view
    in_weight, in_bias = stacked(lambda m: m.in_proj.weight), stacked(lambda m: m.in_proj.bias)
    xs = channel_major(in_weight[:, :inner], None if in_bias is None else in_bias[:, :inner], normed)
    z = channel_major(in_weight[:, inner:], None if in_bias is None else in_bias[:, inner:], normed)
    conv_bias = stacked(lambda m: m.conv1d.bias)
    xs = causal_conv1d(xs.view(batch, k * inner, length), stacked(lambda m: m.conv1d.weight).flatten(0, 1),
                       None if conv_bias is None else conv_bias.flatten(), activation="silu")
    projected = torch.matmul(stacked(lambda m: m.x_proj.weight), xs.view(batch, k, inner, length))
    dt, B, C = projected.split([rank, state, state], dim=2)  # (batch, K, r | N | N, L) views
    delta = torch.matmul(stacked(lambda m: m.dt_proj.weight), dt).view(batch, k * inner, length)
    y = selective_scan(
        xs, delta, -torch.exp(stacked(lambda m: m.A_log).flatten(0, 1).float()), B, C,
        stacked(lambda m: m.D).flatten().float(), z=z.view(batch, k * inner, length),
        delta_bias=stacked(lambda m: m.dt_proj.bias).flatten().float(), delta_softplus=True, backend=first.scan_backend,
    )
    # (batch, K, L, inner) @ (K, inner, dim): back to token-major for the residual
    out = torch.matmul(y.view(batch, k, inner, length).transpose(-1, -2),
                       stacked(lambda m: m.out_proj.weight).transpose(-1, -2))
    out_bias = stacked(lambda m: m.out_proj.bias)
    if out_bias is not None:
        out = out + out_bias[None, :, None, :]
    return x + out
