"""ET-MVSNet's epipolar transformer (the paper's "ET" aggregation ablation, 1.09 M parameters in the full network)."""
from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from mvsmamba.models.aggregation.base import FeatureAggregation
from mvsmamba.models.cost_volume import projection


def sine_position(height: int, width: int, channels: int, device=None) -> torch.Tensor:
    """DETR-style sine embedding of pixel (y+1, x+1), y first, unnormalised: (H*W, C)."""
    half = channels // 2
    dim_t = 10000.0 ** (2 * (torch.arange(half, device=device) // 2) / half)

    def embed(coord):  # (N,) -> (N, half), sin/cos interleaved
        p = coord[:, None] / dim_t
        return torch.stack((p[:, 0::2].sin(), p[:, 1::2].cos()), dim=2).flatten(1)

    y, x = torch.meshgrid(torch.arange(1, height + 1, device=device, dtype=torch.float32),
                          torch.arange(1, width + 1, device=device, dtype=torch.float32), indexing="ij")
    return torch.cat((embed(y.reshape(-1)), embed(x.reshape(-1))), dim=1)


@torch.no_grad()
def epipolar_line_pairs(reference_proj: torch.Tensor, source_proj: torch.Tensor, height: int, width: int,
                        slope_step: float = 0.1, intercept_step: float = 10.0, line_width: float = 1.0,
                        max_unique: int = 500, chunk: int = 256) -> tuple[torch.Tensor, torch.Tensor]:
    """Line ids per pixel (ET-MVSNet's ``epipolar_search`` + the intersection of ``map2seq``), -1 on no line.

    *_proj (4, 4) world-to-pixel projections at this resolution. Each reference pixel is labelled with the
    quantised (slope, intercept) of its epipolar line in the source; a source pixel within ``line_width`` of a
    quantised line gets its label (the last line in (slope, intercept) order wins). Returns reference and source
    ids (H*W,) numbered 0..L-1 over the lines that exist on both sides.
    """
    device = reference_proj.device
    m = source_proj.double() @ torch.linalg.inv(reference_proj.double())
    y, x = torch.meshgrid(torch.arange(height, device=device, dtype=torch.float64),
                          torch.arange(width, device=device, dtype=torch.float64), indexing="ij")
    x, y = x.reshape(-1), y.reshape(-1)
    a_vec = m[:3, :3] @ torch.stack((x, y, torch.ones_like(x)))  # vanishing points (depth -> infinity)
    t = m[:3, 3]  # epipole, homogeneous
    # line through epipole and vanishing point: t x A; unlike ET's t/t3 form it stays valid when t3 = 0
    la = t[1] * a_vec[2] - t[2] * a_vec[1]
    lb = t[2] * a_vec[0] - t[0] * a_vec[2]
    lc = t[0] * a_vec[1] - t[1] * a_vec[0]
    slope, intercept = -la / (lb + 1e-10), -lc / (lb + 1e-10)  # v = k u + b
    inverse = bool(slope.abs().max() >= 5)
    if inverse:  # steep lines: u = k v + b
        slope, intercept = -lb / (la + 1e-10), -lc / (la + 1e-10)
    # the tiny offset keeps exact grid values (e.g. rows) from flooring one step down through rounding
    slope = slope_step * torch.floor(slope / slope_step + 1e-6)
    intercept = intercept_step * torch.floor(intercept / intercept_step + 1e-6)
    none = torch.full((height * width,), -1, dtype=torch.long, device=device)
    if len(torch.unique(slope)) > max_unique or len(torch.unique(intercept)) > max_unique:
        return none, none.clone()
    lines, ref_ids = torch.unique(torch.stack((slope, intercept), 1), dim=0, return_inverse=True)
    free, along = (x, y) if inverse else (y, x)
    src_ids = none.clone()
    for start in range(0, len(lines), chunk):  # vectorised over lines, chunked for memory
        k, b = lines[start:start + chunk].T
        hit = (free[None] - (k[:, None] * along[None] + b[:, None])).abs() < line_width
        label = torch.arange(start, start + len(k), device=device)[:, None]
        src_ids = torch.maximum(src_ids, torch.where(hit, label, -1).amax(0))
    present = torch.zeros(len(lines), dtype=torch.bool, device=device)
    present[src_ids[src_ids >= 0]] = True
    compact = present.long().cumsum(0) - 1
    ref_ids = torch.where(present[ref_ids], compact[ref_ids], -1)
    src_ids = torch.where(src_ids >= 0, compact[src_ids.clamp(min=0)], -1)
    return ref_ids, src_ids


def _pack(ids: torch.Tensor, values: torch.Tensor, count: int):
    """Gather pixels (N,) ids / (N, C) values into padded lines (count, Lmax, C); returns pad mask and slots."""
    where = (ids >= 0).nonzero().squeeze(1)
    line = ids[where]
    order = torch.argsort(line, stable=True)
    where, line = where[order], line[order]
    sizes = torch.bincount(line, minlength=count)
    slot = torch.arange(len(line), device=ids.device) - (sizes.cumsum(0) - sizes)[line]
    packed = values.new_zeros(count, int(sizes.max()), values.shape[-1])
    packed[line, slot] = values[where]
    pad = torch.ones(packed.shape[:2], dtype=torch.bool, device=ids.device)
    pad[line, slot] = False
    return packed, pad, (where, line, slot)


def _tokens(f: torch.Tensor) -> torch.Tensor:
    """(N, C, H, W) -> (N*H*W, C), pixel-major."""
    return f.flatten(2).transpose(1, 2).reshape(-1, f.shape[1])


class EpipolarTransformerLayer(nn.Module):
    """Post-norm layer: source self-attention along its line, cross-attention to the reference line, FFN."""

    def __init__(self, d_model: int, heads: int, ffn: int, dropout: float):
        super().__init__()
        self.self_attn = nn.MultiheadAttention(d_model, heads, dropout=dropout, batch_first=True)
        self.cross_attn = nn.MultiheadAttention(d_model, heads, dropout=dropout, batch_first=True)
        self.dropout = nn.Dropout(dropout)
        self.norm1, self.norm2, self.norm3 = (nn.LayerNorm(d_model) for _ in range(3))
        self.linear1, self.linear2 = nn.Linear(d_model, ffn), nn.Linear(ffn, d_model)

    def forward(self, src, ref, src_pos, ref_pos, src_pad, ref_pad):
        """src (L, Ns, C), ref (L, Nr, C) padded lines, *_pad True on padding -> updated src (L, Ns, C)."""
        q = src + src_pos
        src = self.norm1(src + self.dropout(self.self_attn(q, q, src, key_padding_mask=src_pad,
                                                           need_weights=False)[0]))
        src = self.norm2(src + self.dropout(self.cross_attn(src + src_pos, ref + ref_pos, ref, key_padding_mask=ref_pad,
                                                            need_weights=False)[0]))
        return self.norm3(src + self.dropout(self.linear2(self.dropout(F.relu(self.linear1(src))))))


class EpipolarAggregation(FeatureAggregation):
    """Epipolar transformer on each source's encoder feature at ``scale`` (1/8); the reference is unchanged."""

    #: the attention heads split the same projections, dropout and the line quantisation own no weights
    WEIGHT_FREE_OPTIONS = ("heads", "dropout", "slope_step", "intercept_step", "line_width", "max_unique")

    def __init__(self, encoder_channels=(64, 32, 16, 8), decoder_channels=64, scale: int = 0, heads: int = 4,
                 layers: int = 1, ffn: int = 256, dropout: float = 0.1, slope_step: float = 0.1,
                 intercept_step: float = 10.0, line_width: float = 1.0, max_unique: int = 500):
        super().__init__()
        self.scale = scale
        self.heads, self.dropout = heads, dropout
        self.slope_step, self.intercept_step, self.line_width = slope_step, intercept_step, line_width
        self.max_unique = max_unique
        channels = encoder_channels[scale]
        self.layers = nn.ModuleList(EpipolarTransformerLayer(channels, heads, ffn, dropout) for _ in range(layers))
        for p in self.layers.parameters():
            if p.dim() > 1:
                nn.init.xavier_uniform_(p)
        self.fill = nn.Conv2d(channels, channels, 3, padding=1, bias=False)  # ET's `la`: pixels on no line
        self.residual = nn.Conv2d(channels, channels, 1, bias=False)  # ET's `res`

    def encoder(self, features: list[torch.Tensor],
                proj_matrices: dict[str, torch.Tensor] | None = None) -> list[torch.Tensor]:
        """features[scale] (B, V, C, H, W), view 0 the reference; needs proj_matrices[f"stage{scale+1}"]."""
        if proj_matrices is None:
            raise ValueError("EpipolarAggregation needs the cameras: proj_matrices must not be None")
        x = features[self.scale]
        batch, views, channels, height, width = x.shape
        if views < 2:
            return features
        proj = proj_matrices[f"stage{self.scale + 1}"]
        pixels = height * width
        ref_ids, src_ids, active, offset = [], [], [], 0
        for b in range(batch):
            reference = projection(proj[b:b + 1, 0])[0]
            for v in range(1, views):
                r, s = epipolar_line_pairs(reference, projection(proj[b:b + 1, v])[0], height, width,
                                           slope_step=self.slope_step, intercept_step=self.intercept_step,
                                           line_width=self.line_width, max_unique=self.max_unique)
                lines = int(r.max()) + 1
                ok = lines > 1  # ET-MVSNet skips a pair with at most one common line
                active.append(ok)
                ref_ids.append(torch.where(r >= 0, r + offset, -1) if ok else torch.full_like(r, -1))
                src_ids.append(torch.where(s >= 0, s + offset, -1) if ok else torch.full_like(s, -1))
                offset += lines if ok else 0
        if offset == 0:
            return features
        src = x[:, 1:].flatten(0, 1)  # (N, C, H, W), N = B*(V-1)
        ref = x[:, :1].expand(-1, views - 1, -1, -1, -1).flatten(0, 1)
        pos = sine_position(height, width, channels, x.device).to(x.dtype).repeat(len(src), 1)
        ref_seq, ref_pad, _ = _pack(torch.cat(ref_ids), _tokens(ref), offset)
        src_seq, src_pad, src_at = _pack(torch.cat(src_ids), _tokens(src), offset)
        ref_pos = _pack(torch.cat(ref_ids), pos, offset)[0]
        src_pos = _pack(torch.cat(src_ids), pos, offset)[0]
        for layer in self.layers:
            src_seq = layer(src_seq, ref_seq, src_pos, ref_pos, src_pad, ref_pad)
        where, line, slot = src_at
        enhanced = src_seq.new_zeros(len(src) * pixels, channels).index_put((where,), src_seq[line, slot])
        on_line = torch.zeros(len(src) * pixels, dtype=torch.bool, device=x.device)
        on_line[where] = True
        enhanced = enhanced.view(len(src), height, width, channels).permute(0, 3, 1, 2)
        on_line = on_line.view(len(src), 1, height, width)
        enhanced = torch.where(on_line, enhanced, self.fill(enhanced))
        active = torch.tensor(active, device=x.device).view(-1, 1, 1, 1)
        out = torch.where(active, src + self.residual(enhanced), src)
        out = torch.cat((x[:, :1], out.unflatten(0, (batch, views - 1))), dim=1)
        return [out if i == self.scale else f for i, f in enumerate(features)]
