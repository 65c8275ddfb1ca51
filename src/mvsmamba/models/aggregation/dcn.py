"""TransMVSNet's adaptive receptive-field heads (modulated deformable convolutions) as FPN output heads."""
from __future__ import annotations

import math
from typing import Sequence

import torch
import torch.nn.functional as F
from torch import nn
from torchvision.ops import deform_conv2d

from mvsmamba.models import fast_paths
from mvsmamba.models.aggregation.base import FeatureAggregation


def gathered_deform_conv2d(x: torch.Tensor, offset: torch.Tensor, weight: torch.Tensor, bias: torch.Tensor | None,
                           padding: int, mask: torch.Tensor) -> torch.Tensor:
    """torchvision's ``deform_conv2d`` (stride 1, dilation 1, one offset group) as, per kernel tap, one weighted
    gather of the four bilinear corners (``embedding_bag`` over the pixels as rows) and one matrix product.

    Plain autograd differentiates it, with torchvision's gradients: the corner weights are differentiable in the
    offsets and the corners' indices are not, which is torchvision's one-sided slope where a coordinate is an integer
    (zero offsets, so at initialisation). Corners outside the image read zeros, as torchvision's do.
    x (N, C, H, W); offset (N, 2k², H, W) as interleaved (dy, dx) per tap; mask (N, k², H, W);
    weight (O, C, k, k); bias (O,) -> (N, O, H, W).
    """
    batch, channels, height, width = x.shape
    out_channels, _, kh, kw = weight.shape
    pixels = x.permute(0, 2, 3, 1).reshape(batch * height * width, channels)
    ys = torch.arange(height, device=x.device, dtype=x.dtype).view(1, height, 1)
    xs = torch.arange(width, device=x.device, dtype=x.dtype).view(1, 1, width)
    first_pixel = (torch.arange(batch, device=x.device) * (height * width)).view(batch, 1, 1)
    out = None
    for tap in range(kh * kw):
        row, column = divmod(tap, kw)
        sample_y = ys + (row - padding) + offset[:, 2 * tap]
        sample_x = xs + (column - padding) + offset[:, 2 * tap + 1]
        top, left = torch.floor(sample_y.detach()), torch.floor(sample_x.detach())
        below, right = sample_y - top, sample_x - left  # bilinear fractions, differentiable in the offsets
        top, left = top.long(), left.long()
        indices, weights = [], []
        for dy, dx, corner_weight in ((0, 0, (1 - below) * (1 - right)), (0, 1, (1 - below) * right),
                                      (1, 0, below * (1 - right)), (1, 1, below * right)):
            cy, cx = top + dy, left + dx
            inside = (cy >= 0) & (cy < height) & (cx >= 0) & (cx < width)
            indices.append(torch.where(inside, first_pixel + cy * width + cx, 0))
            weights.append(corner_weight * mask[:, tap] * inside)
        sampled = F.embedding_bag(torch.stack(indices, -1).view(-1, 4), pixels,
                                  per_sample_weights=torch.stack(weights, -1).view(-1, 4), mode="sum")
        term = sampled @ weight[:, :, row, column].t()
        out = term if out is None else out + term
    if bias is not None:
        out = out + bias
    return out.view(batch, height, width, out_channels).permute(0, 3, 1, 2)


class ModulatedDeformConv(nn.Module):
    """DCNv2, 3x3, stride 1: offsets and masks from a 3x3 conv with bias (zero-initialised, so it starts as a plain
    conv with masks 0.5); the deformable conv itself has a bias, as in TransMVSNet's ``DCN``."""

    def __init__(self, in_channels: int, out_channels: int, kernel_size: int = 3):
        super().__init__()
        self.padding = kernel_size // 2
        self.weight = nn.Parameter(torch.empty(out_channels, in_channels, kernel_size, kernel_size))
        self.bias = nn.Parameter(torch.zeros(out_channels))
        self.conv_offset_mask = nn.Conv2d(in_channels, 3 * kernel_size * kernel_size, kernel_size,
                                          padding=self.padding, bias=True)
        stdv = 1.0 / math.sqrt(in_channels * kernel_size * kernel_size)
        nn.init.uniform_(self.weight, -stdv, stdv)
        nn.init.zeros_(self.conv_offset_mask.weight)
        nn.init.zeros_(self.conv_offset_mask.bias)

    def deform(self, x: torch.Tensor, offset: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        """x (N, C, H, W), offset (N, 2k², H, W), mask (N, k², H, W) -> (N, C_out, H, W)."""
        if fast_paths.enabled() and x.device.type == "cpu":
            return self.deform_fast(x, offset, mask)
        return self.deform_plain(x, offset, mask)

    def deform_plain(self, x: torch.Tensor, offset: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        """torchvision's deformable convolution."""
        return deform_conv2d(x, offset, self.weight, self.bias, padding=(self.padding, self.padding), mask=mask)

    def deform_fast(self, x: torch.Tensor, offset: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        """The same as row gathers per tap (:func:`gathered_deform_conv2d`), in training and inference."""
        return gathered_deform_conv2d(x, offset, self.weight, self.bias, self.padding, mask)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        o1, o2, mask = torch.chunk(self.conv_offset_mask(x), 3, dim=1)
        # TransMVSNet's layout: the first two thirds, concatenated, are torchvision's interleaved (dy, dx) offsets
        return self.deform(x, torch.cat((o1, o2), dim=1), torch.sigmoid(mask))


class DeformableHead(nn.Sequential):
    """conv3x3+BN+ReLU, (DCN+BN+ReLU) x2, DCN: (N, C_in, H, W) -> (N, C_out, H, W); TransMVSNet's ``out2``/``out3``."""

    def __init__(self, in_channels: int, out_channels: int, width: int | None = None, first_kernel: int = 3):
        width = width or in_channels
        super().__init__(
            nn.Conv2d(in_channels, width, first_kernel, padding=first_kernel // 2, bias=False), nn.BatchNorm2d(width), nn.ReLU(inplace=True),
            ModulatedDeformConv(width, width), nn.BatchNorm2d(width), nn.ReLU(inplace=True),
            ModulatedDeformConv(width, width), nn.BatchNorm2d(width), nn.ReLU(inplace=True),
            ModulatedDeformConv(width, out_channels),
        )


class DeformableAggregation(FeatureAggregation):
    """Deformable output heads on all four FPN scales, per view with shared weights.

    As in TransMVSNet, head s maps the 64-channel decoder feature at scale s to the scale's output channels, i.e. it
    *replaces* the FPN's plain output conv: the ``decoder`` hook keeps the feature, the ``outputs`` hook puts the
    head's result in place of the FPN's ``stage{s+1}``. The FPN's own ``out1..out4`` are then unused
    (:attr:`replaces_output_convs`); only without them does the network have the paper's 1.65 M parameters.
    """

    #: tells the FPN that its own output convs are superseded (the heads alone have 700,604 parameters)
    replaces_output_convs = True

    def __init__(self, encoder_channels: Sequence[int] = (64, 32, 16, 8), decoder_channels: int = 64, *,
                 first_kernels: Sequence[int] = (3, 3, 3, 3)):
        super().__init__()
        # TransMVSNet's coarsest head starts with a 1x1 conv; the paper's 1.65 M needs 3x3 at every scale (default)
        self.heads = nn.ModuleList(DeformableHead(decoder_channels, c, decoder_channels, k)
                                   for c, k in zip(encoder_channels, first_kernels, strict=True))
        self._decoder_features: dict[int, torch.Tensor] = {}

    def decoder(self, scale: int, features: torch.Tensor) -> torch.Tensor:
        """(B*V, 64, H_s, W_s), unchanged; kept for the head of this scale."""
        self._decoder_features[scale] = features
        return features

    def head(self, scale: int, features: torch.Tensor) -> torch.Tensor:
        """(B*V, 64, H_s, W_s) -> (B*V, C_s, H_s, W_s)."""
        return self.heads[scale](features)

    def outputs(self, outputs: dict[str, torch.Tensor], views: int) -> dict[str, torch.Tensor]:
        kept, self._decoder_features = self._decoder_features, {}
        if len(kept) != len(self.heads):
            raise RuntimeError("the dcn heads need the decoder hook to run at every scale before the outputs hook")
        return {f"stage{s + 1}": self.head(s, kept[s]) for s in range(len(self.heads))}
