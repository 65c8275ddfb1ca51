"""Feature pyramid network (base 8 channels) with the aggregation hooks of :class:`FeatureAggregation`."""
from __future__ import annotations

from typing import Callable

import torch
import torch.nn.functional as F
from torch import nn

from mvsmamba.models import fast_paths
from mvsmamba.models.aggregation.base import FeatureAggregation


class ConvBnReLU(nn.Module):
    """Conv2d (no bias) + BatchNorm + ReLU; names ``conv``/``bn`` as in the authors' release."""

    def __init__(self, in_channels: int, out_channels: int, kernel_size: int, stride: int = 1):
        super().__init__()
        self.conv = nn.Conv2d(in_channels, out_channels, kernel_size, stride=stride, padding=kernel_size // 2, bias=False)
        self.bn = nn.BatchNorm2d(out_channels)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return F.relu(self.bn(self.conv(x)), inplace=True)


def _upsample2(x: torch.Tensor) -> torch.Tensor:
    return F.interpolate(x, scale_factor=2, mode="bilinear", align_corners=True)


def add_upsampled_(target: torch.Tensor, coarse: torch.Tensor) -> torch.Tensor:
    """target (N, C, 2h, 2w) += bilinear x2 (align_corners) of coarse (N, C, h, w), in place; returns target."""
    if fast_paths.enabled() and not fast_paths.needs_grad(target, coarse):
        return add_upsampled_fast(target, coarse)
    return add_upsampled_plain(target, coarse)


def add_upsampled_plain(target: torch.Tensor, coarse: torch.Tensor) -> torch.Tensor:
    return target.add_(_upsample2(coarse))


def add_upsampled_fast(target: torch.Tensor, coarse: torch.Tensor) -> torch.Tensor:
    """One sample at a time, so the upsampled tensor never exists whole: at full resolution it would be (5, 64, 512,
    640), 400 MB for one 5-view 512x640 inference, and a CPU process either pays for every fresh buffer that large
    in page faults or keeps a hole that size in its heap. Inference only: in-place sums on slices would make the
    backward copy the gradient of target."""
    for sample in range(target.shape[0]):
        target[sample:sample + 1].add_(_upsample2(coarse[sample:sample + 1]))
    return target


class FeatureNet(nn.Module):
    """FPN: encoder 8-16-32-64 channels at 1, 1/2, 1/4, 1/8; decoder at 64 channels; outputs 64/32/16/8 channels.

    ``aggregation`` is a :class:`FeatureAggregation` or a factory called with the keywords ``encoder_channels`` and
    ``decoder_channels``; its hooks (all declared on :class:`FeatureAggregation`) run at fixed points of
    :meth:`forward`.
    """

    def __init__(self, base_channels: int = 8,
                 aggregation: FeatureAggregation | Callable[..., FeatureAggregation] | None = None):
        super().__init__()
        c = base_channels
        self.conv0 = nn.Sequential(ConvBnReLU(3, c, 3), ConvBnReLU(c, c, 3))
        self.conv1 = nn.Sequential(ConvBnReLU(c, 2 * c, 5, 2), ConvBnReLU(2 * c, 2 * c, 3), ConvBnReLU(2 * c, 2 * c, 3))
        self.conv2 = nn.Sequential(ConvBnReLU(2 * c, 4 * c, 5, 2), ConvBnReLU(4 * c, 4 * c, 3), ConvBnReLU(4 * c, 4 * c, 3))
        self.conv3 = nn.Sequential(ConvBnReLU(4 * c, 8 * c, 5, 2), ConvBnReLU(8 * c, 8 * c, 3), ConvBnReLU(8 * c, 8 * c, 3))
        width = 8 * c
        self.inner1 = nn.Conv2d(4 * c, width, 1, bias=True)
        self.inner2 = nn.Conv2d(2 * c, width, 1, bias=True)
        self.inner3 = nn.Conv2d(c, width, 1, bias=True)
        self.out1 = nn.Conv2d(width, 8 * c, 1, bias=False)
        self.out2 = nn.Conv2d(width, 4 * c, 3, padding=1, bias=False)
        self.out3 = nn.Conv2d(width, 2 * c, 3, padding=1, bias=False)
        self.out4 = nn.Conv2d(width, c, 3, padding=1, bias=False)
        #: channels of the outputs stage1..stage4
        self.out_channels = (8 * c, 4 * c, 2 * c, c)
        #: encoder channels at paper scales s = 0..3 (coarse to fine)
        self.encoder_channels = (8 * c, 4 * c, 2 * c, c)
        if aggregation is None:
            aggregation = FeatureAggregation()
        elif not isinstance(aggregation, nn.Module):
            aggregation = aggregation(encoder_channels=self.encoder_channels, decoder_channels=width)
        self.aggregation = aggregation
        if aggregation.replaces_output_convs:
            # variants with their own output heads (TransMVSNet's deformable heads) read the 64-channel decoder
            # features instead of these convolutions
            self.out1 = self.out2 = self.out3 = self.out4 = nn.Identity()

    def forward(self, imgs: torch.Tensor, proj_matrices: dict[str, torch.Tensor] | None = None) -> dict[str, torch.Tensor]:
        """imgs (B, V, 3, H, W) -> dict stage1..stage4 of (B, V, C_s, H/8..H, W/8..W); cameras go to the aggregation."""
        batch, views = imgs.shape[:2]
        x = imgs.flatten(0, 1)
        if fast_paths.enabled() and x.device.type == "cpu":
            # the fast path: oneDNN's CPU convolutions run on channels-last tensors without reordering each one to
            # its blocked layout and back; every later convolution inherits the format
            x = x.contiguous(memory_format=torch.channels_last)
        conv0 = self.conv0(x)
        conv1 = self.conv1(conv0)
        conv2 = self.conv2(conv1)
        conv3 = self.conv3(conv2)
        encoder = [f.unflatten(0, (batch, views)) for f in (conv3, conv2, conv1, conv0)]
        encoder = [f.flatten(0, 1) for f in self.aggregation.encoder(encoder, proj_matrices)]

        intra = self.aggregation.decoder(0, encoder[0])
        outputs = {"stage1": self.out1(intra)}
        laterals = (self.inner1, self.inner2, self.inner3)
        heads = (self.out2, self.out3, self.out4)
        for scale, (lateral, head) in enumerate(zip(laterals, heads), start=1):
            # in place on the lateral's fresh output (the sum's backward needs neither operand): one full-resolution
            # buffer fewer (see add_upsampled_)
            intra = add_upsampled_(lateral(encoder[scale]), intra)
            intra = self.aggregation.decoder(scale, intra)
            outputs[f"stage{scale + 1}"] = head(intra)
        outputs = self.aggregation.outputs(outputs, views)
        return {k: v.unflatten(0, (batch, views)) for k, v in outputs.items()}
