"""Cost-volume regularizer: the lightweight U-Net of MVSTER/MVSMamba over (group, depth, H, W) volumes."""
from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn


def _onednn_applies(x: torch.Tensor, weight: torch.Tensor) -> bool:
    """True for float32 CPU work outside autocast, where oneDNN (mkldnn) can run the convolution directly."""
    return (x.device.type == "cpu" and x.dtype == torch.float32 and weight.dtype == torch.float32
            and torch.backends.mkldnn.is_available() and torch.backends.mkldnn.enabled
            and not torch.is_autocast_enabled("cpu"))


def conv3d(x: torch.Tensor, conv: nn.Conv3d) -> torch.Tensor:
    """``conv(x)``, through oneDNN on CPU. PyTorch's own choice sends these volumes at batch 1 to its slow reference
    loop (it sizes a 5-D input by N*C*D*H, which is small for a few hypotheses), 10-20x slower here."""
    if _onednn_applies(x, conv.weight) and conv.padding_mode == "zeros" and not isinstance(conv.padding, str):
        return torch.mkldnn_convolution(x, conv.weight, conv.bias, conv.padding, conv.stride, conv.dilation,
                                        conv.groups)
    return conv(x)


def conv_transpose3d(x: torch.Tensor, conv: nn.ConvTranspose3d) -> torch.Tensor:
    """``conv(x)`` for a spatial-only (1 x k x k) transposed convolution, as a 2-D one over the hypotheses folded
    into the batch on CPU (PyTorch's 3-D choice at batch 1 is the slow reference loop, as in :func:`conv3d`)."""
    spatial_only = (conv.kernel_size[0] == 1 and conv.stride[0] == 1 and conv.padding[0] == 0
                    and conv.output_padding[0] == 0 and conv.dilation[0] == 1)
    if not (spatial_only and _onednn_applies(x, conv.weight)):
        return conv(x)
    batch, channels, depth, height, width = x.shape
    flat = x.transpose(1, 2).reshape(batch * depth, channels, height, width)
    y = F.conv_transpose2d(flat, conv.weight[:, :, 0], conv.bias, conv.stride[1:], conv.padding[1:],
                           conv.output_padding[1:], conv.groups, conv.dilation[1:])
    return y.view(batch, depth, *y.shape[1:]).transpose(1, 2).contiguous()


class ConvBnReLU3D(nn.Module):
    def __init__(self, in_channels: int, out_channels: int, kernel_size=3, stride=1, padding=1):
        super().__init__()
        self.conv = nn.Conv3d(in_channels, out_channels, kernel_size, stride=stride, padding=padding, bias=False)
        self.bn = nn.BatchNorm3d(out_channels)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return F.relu(self.bn(conv3d(x, self.conv)), inplace=True)


class _UpConvBnReLU3D(nn.Sequential):
    """[ConvTranspose3d, BatchNorm3d, ReLU] (the release's layer indices 0, 1, 2), with the transposed convolution
    through :func:`conv_transpose3d`."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self[2](self[1](conv_transpose3d(x, self[0])))


def _down(cin: int, cout: int, stride: int) -> ConvBnReLU3D:
    """Spatial-only 1x3x3 convolution (stride 1 or 2 in H and W)."""
    return ConvBnReLU3D(cin, cout, (1, 3, 3), (1, stride, stride), (0, 1, 1))


def _up(cin: int, cout: int) -> nn.Sequential:
    return _UpConvBnReLU3D(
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
        return conv3d(x, self.prob).squeeze(1)
