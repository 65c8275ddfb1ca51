"""TransMVSNet's feature matching transformer (FMT) on the 1/8 features, with its top-down pathway."""
from __future__ import annotations

import math
from typing import Sequence

import torch
import torch.nn.functional as F
from torch import nn

from mvsmamba.models.aggregation.base import FeatureAggregation


def elu_feature_map(x: torch.Tensor) -> torch.Tensor:
    return F.elu(x) + 1


def linear_attention(q: torch.Tensor, k: torch.Tensor, v: torch.Tensor, eps: float = 1e-6) -> torch.Tensor:
    """Kernelised attention with phi = elu + 1 in O(N): q (N, L, H, D), k (N, S, H, D), v (N, S, H, M) -> (N, L, H, M)."""
    q, k = elu_feature_map(q), elu_feature_map(k)
    kv = torch.einsum("nshd,nshm->nhmd", k, v)
    z = 1.0 / (torch.einsum("nlhd,nhd->nlh", q, k.sum(dim=1)) + eps)
    return torch.einsum("nlhd,nhmd,nlh->nlhm", q, kv, z)


def sine_position_encoding(channels: int, height: int, width: int, *, device=None, dtype=None) -> torch.Tensor:
    """LoFTR's 2-D sine encoding (the bug-fixed one), positions from 1: (1, C, H, W), C a multiple of 4."""
    y = torch.arange(1, height + 1, device=device, dtype=torch.float32)[:, None].expand(height, width)
    x = torch.arange(1, width + 1, device=device, dtype=torch.float32)[None, :].expand(height, width)
    div = torch.exp(torch.arange(0, channels // 2, 2, device=device, dtype=torch.float32)
                    * (-math.log(10000.0) / (channels // 2)))[:, None, None]
    pe = torch.zeros(channels, height, width, device=device)
    pe[0::4], pe[1::4] = torch.sin(x * div), torch.cos(x * div)
    pe[2::4], pe[3::4] = torch.sin(y * div), torch.cos(y * div)
    return pe.unsqueeze(0).to(dtype)


class EncoderLayer(nn.Module):
    """Linear-attention layer, post-norm: x = norm1(x + attn(x, source)); x = norm2(x + FFN(x)). (N, L, C) tokens."""

    def __init__(self, d_model: int = 64, nhead: int = 8, d_ff: int = 128):
        super().__init__()
        self.nhead = nhead
        self.query_projection = nn.Linear(d_model, d_model)
        self.key_projection = nn.Linear(d_model, d_model)
        self.value_projection = nn.Linear(d_model, d_model)
        self.out_projection = nn.Linear(d_model, d_model)
        self.linear1 = nn.Linear(d_model, d_ff)
        self.linear2 = nn.Linear(d_ff, d_model)
        self.norm1 = nn.LayerNorm(d_model)
        self.norm2 = nn.LayerNorm(d_model)

    def forward(self, x: torch.Tensor, source: torch.Tensor) -> torch.Tensor:
        """x (N, L, C) attends to source (N, S, C) -> (N, L, C)."""
        n, length, _ = x.shape
        q = self.query_projection(x).view(n, length, self.nhead, -1)
        k = self.key_projection(source).view(n, source.shape[1], self.nhead, -1)
        v = self.value_projection(source).view(n, source.shape[1], self.nhead, -1)
        x = self.norm1(x + self.out_projection(linear_attention(q, k, v).reshape(n, length, -1)))
        return self.norm2(x + self.linear2(F.relu(self.linear1(x))))


class FMT(nn.Module):
    """Self/cross layers with separate weights; the reference passes only the self layers, a source all of them,
    its i-th cross layer attending to the reference after i+1 self layers."""

    def __init__(self, d_model: int = 64, nhead: int = 8, d_ff: int = 128, layer_names: Sequence[str] = ("self", "cross") * 4):
        super().__init__()
        if list(layer_names) != ["self", "cross"] * (len(layer_names) // 2):
            raise ValueError(f"layer_names must alternate self, cross; got {layer_names}")
        self.d_model = d_model
        self.layers = nn.ModuleList(EncoderLayer(d_model, nhead, d_ff) for _ in layer_names)
        for p in self.parameters():
            if p.dim() > 1:
                nn.init.xavier_uniform_(p)

    def forward(self, reference: torch.Tensor, sources: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """reference (B, C, H, W), sources (B, S, C, H, W) -> the same shapes, transformed."""
        b, s, c, h, w = sources.shape
        pe = sine_position_encoding(c, h, w, device=reference.device, dtype=reference.dtype)
        ref = (reference + pe).flatten(2).transpose(1, 2)
        src = (sources.flatten(0, 1) + pe).flatten(2).transpose(1, 2)
        for self_layer, cross_layer in zip(self.layers[0::2], self.layers[1::2]):
            ref = self_layer(ref, ref)
            src = self_layer(src, src)
            src = cross_layer(src, ref.repeat_interleave(s, dim=0))
        ref = ref.transpose(1, 2).reshape(b, c, h, w)
        return ref, src.transpose(1, 2).reshape(b, s, c, h, w)


class FMTAggregation(FeatureAggregation):
    """FMT on ``stage1`` (64 channels, 1/8), then per finer stage k: smooth3x3(up(reduce1x1(stage k-1)) + stage k)."""

    #: the attention heads split the same projections
    WEIGHT_FREE_OPTIONS = ("nhead",)

    def __init__(self, encoder_channels: Sequence[int] = (64, 32, 16, 8), decoder_channels: int = 64, *,
                 nhead: int = 8, d_ff: int = 128, num_layers: int = 8):
        super().__init__()
        self.nhead = nhead
        ch = list(encoder_channels)
        self.fmt = FMT(ch[0], nhead, d_ff, ("self", "cross") * (num_layers // 2))
        self.reductions = nn.ModuleList(nn.Conv2d(a, b, 1, bias=False) for a, b in zip(ch[:-1], ch[1:]))
        self.smooths = nn.ModuleList(nn.Conv2d(c, c, 3, padding=1, bias=False) for c in ch[1:])

    def outputs(self, outputs: dict[str, torch.Tensor], views: int) -> dict[str, torch.Tensor]:
        """stage1..stage4 (B*V, C_s, H_s, W_s), view 0 the reference -> the same shapes."""
        if views < 2:
            raise ValueError("FMT needs a reference and at least one source view")
        first = outputs["stage1"].unflatten(0, (-1, views))
        ref, src = self.fmt(first[:, 0], first[:, 1:])
        coarser = torch.cat((ref[:, None], src), dim=1).flatten(0, 1)
        result = {"stage1": coarser}
        for k, (reduce, smooth) in enumerate(zip(self.reductions, self.smooths), start=2):
            lateral = outputs[f"stage{k}"]
            # TransMVSNet upsamples to the lateral's size with bilinear, align_corners=False
            up = F.interpolate(reduce(coarser), size=lateral.shape[-2:], mode="bilinear", align_corners=False)
            coarser = result[f"stage{k}"] = smooth(up + lateral)
        return result
