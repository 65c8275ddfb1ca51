"""Cost-volume regularizer: the lightweight U-Net of MVSTER/MVSMamba over (group, depth, H, W) volumes."""
from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn


class ConvBnReLU3D(nn.Module):
    def __init__(self, in_channels: int, out_channels: int, kernel_size=3, stride=1, padding=1):
        super().__init__()
        self.conv = nn.Conv3d(in_channels, out_channels, kernel_size, stride=stride, padding=padding, bias=False)
        self.bn = nn.BatchNorm3d(out_channels)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return F.relu(self.bn(self.conv(x)), inplace=True)


def _down(cin: int, cout: int, stride: int) -> ConvBnReLU3D:
    """Spatial-only 1x3x3 convolution (stride 1 or 2 in H and W)."""
    return ConvBnReLU3D(cin, cout, (1, 3, 3), (1, stride, stride), (0, 1, 1))


def _up(cin: int, cout: int) -> nn.Sequential:
    return nn.Sequential(
        nn.ConvTranspose3d(cin, cout, (1, 3, 3), stride=(1, 2, 2), padding=(0, 1, 1), output_padding=(0, 1, 1), bias=False),
        nn.BatchNorm3d(cout), nn.ReLU(inplace=True))


class CostRegularizer(nn.Module):
    """U-Net with three stride-2 levels; strided and transposed convs are 1x3x3 (spatial only), the convs between them
    full 3x3x3 (they also mix neighbouring hypotheses), as in the authors' release. Output: logits (B, D, H, W).

    Layer names (conv0..conv11, prob) follow the release so its weights map one to one.
    """

    def __init__(self, in_channels: int, base_channels: int = 8):
        super().__init__()
        c = base_channels
        self.conv0 = _down(in_channels, c, 1)
        self.conv1 = _down(c, 2 * c, 2)
        self.conv2 = ConvBnReLU3D(2 * c, 2 * c)
        self.conv3 = _down(2 * c, 4 * c, 2)
        self.conv4 = ConvBnReLU3D(4 * c, 4 * c)
        self.conv5 = _down(4 * c, 8 * c, 2)
        self.conv6 = ConvBnReLU3D(8 * c, 8 * c)
        self.conv7 = _up(8 * c, 4 * c)
        self.conv9 = _up(4 * c, 2 * c)
        self.conv11 = _up(2 * c, c)
        self.prob = nn.Conv3d(c, 1, 1)

    def forward(self, volume: torch.Tensor) -> torch.Tensor:
        """volume (B, G, D, H, W), H and W multiples of 8 -> logits (B, D, H, W)."""
        conv0 = self.conv0(volume)
        conv2 = self.conv2(self.conv1(conv0))
        conv4 = self.conv4(self.conv3(conv2))
        x = self.conv6(self.conv5(conv4))
        x = conv4 + self.conv7(x)
        x = conv2 + self.conv9(x)
        x = conv0 + self.conv11(x)
        return self.prob(x).squeeze(1)
