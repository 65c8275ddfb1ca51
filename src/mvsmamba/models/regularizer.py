"""Cost-volume regularizer: the lightweight U-Net of MVSTER/MVSMamba over (group, depth, H, W) volumes."""
from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from mvsmamba.models import fast_paths


def _slices_apply(x: torch.Tensor, weight: torch.Tensor) -> bool:
    """True for a batch-1 float32 CPU volume outside autocast: the fast path (:mod:`.fast_paths`) runs the
    regularizer as 2-D convolutions over the hypotheses folded into the batch. PyTorch sends 3-D convolutions of a
    batch-1 volume, forward and backward, to its slow reference loop (its oneDNN test sizes a 5-D input by N*C*D*H,
    small for a few hypotheses), while 2-D ones of batch D go to oneDNN. From batch 2 on PyTorch itself picks
    oneDNN, which is then faster than the slices."""
    return (fast_paths.enabled() and x.shape[0] == 1 and x.device.type == "cpu" and x.dtype == torch.float32
            and weight.dtype == torch.float32 and torch.backends.mkldnn.is_available()
            and torch.backends.mkldnn.enabled and not torch.is_autocast_enabled("cpu"))


def _conv_slices(x: torch.Tensor, conv: nn.Conv3d, depth: int) -> torch.Tensor:
    """``conv`` (stride 1 and "same" padding in depth) on slices x (B*D, C, H, W) -> (B*D, O, H', W'). A kernel
    deeper than 1 sees each slice stacked with its neighbours (zeros beyond the ends) as one 2-D convolution."""
    kernel_depth = conv.kernel_size[0]
    if conv.stride[0] != 1 or conv.dilation[0] != 1 or 2 * conv.padding[0] != kernel_depth - 1:
        raise ValueError(f"{conv}: slices need stride 1 and 'same' padding in depth")
    weight = conv.weight
    if kernel_depth > 1:
        slices, channels, height, width = x.shape
        pad = conv.padding[0]
        volume = F.pad(x.view(slices // depth, depth, channels, height, width), (0, 0, 0, 0, 0, 0, pad, pad))
        x = torch.cat([volume[:, k:k + depth] for k in range(kernel_depth)], dim=2)
        x = x.view(slices, kernel_depth * channels, height, width)
        weight = weight.transpose(1, 2).reshape(weight.shape[0], kernel_depth * channels, *weight.shape[3:])
    else:
        weight = weight[:, :, 0]
    return F.conv2d(x, weight, conv.bias, conv.stride[1:], conv.padding[1:], conv.dilation[1:], conv.groups)


def _batch_norm_slices(x: torch.Tensor, norm: nn.BatchNorm3d) -> torch.Tensor:
    """BatchNorm3d over (B, C, D, H, W) is the same per-channel normalisation of the slices (B*D, C, H, W)."""
    return norm(x.unsqueeze(2)).squeeze(2)


class ConvBnReLU3D(nn.Module):
    def __init__(self, in_channels: int, out_channels: int, kernel_size=3, stride=1, padding=1):
        super().__init__()
        self.conv = nn.Conv3d(in_channels, out_channels, kernel_size, stride=stride, padding=padding, bias=False)
        self.bn = nn.BatchNorm3d(out_channels)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return F.relu(self.bn(self.conv(x)), inplace=True)

    def forward_slices(self, x: torch.Tensor, depth: int) -> torch.Tensor:
        """The same on slices (B*D, C, H, W) of a volume with D hypotheses."""
        return F.relu(_batch_norm_slices(_conv_slices(x, self.conv, depth), self.bn), inplace=True)


class _UpConvBnReLU3D(nn.Sequential):
    """[ConvTranspose3d (1 x 3 x 3), BatchNorm3d, ReLU]: the release's layer indices 0, 1, 2."""

    def forward_slices(self, x: torch.Tensor, depth: int) -> torch.Tensor:
        conv = self[0]
        y = F.conv_transpose2d(x, conv.weight[:, :, 0], conv.bias, conv.stride[1:], conv.padding[1:],
                               conv.output_padding[1:], conv.groups, conv.dilation[1:])
        return self[2](_batch_norm_slices(y, self[1]))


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
        if _slices_apply(volume, self.conv0.conv.weight):
            return self.forward_fast(volume)
        return self.forward_plain(volume)

    def forward_plain(self, volume: torch.Tensor) -> torch.Tensor:
        """:meth:`forward` as 3-D convolutions."""
        return self.prob(self._unet(volume, lambda layer, x: layer(x))).squeeze(1)

    def forward_fast(self, volume: torch.Tensor) -> torch.Tensor:
        """:meth:`forward` with the hypotheses folded into the batch, as 2-D convolutions (see :func:`_slices_apply`);
        the same parameters and the same results."""
        batch, groups, depth, height, width = volume.shape
        slices = volume.transpose(1, 2).reshape(batch * depth, groups, height, width)
        x = self._unet(slices, lambda layer, x: layer.forward_slices(x, depth))
        return _conv_slices(x, self.prob, depth).view(batch, depth, height, width)

    def _unet(self, x: torch.Tensor, apply) -> torch.Tensor:
        """The U-Net's wiring up to the probability conv, each layer run as ``apply(layer, input)``."""
        conv0 = apply(self.conv0, x)
        conv2 = apply(self.conv2, apply(self.conv1, conv0))
        conv4 = apply(self.conv4, apply(self.conv3, conv2))
        x = apply(self.conv6, apply(self.conv5, conv4))
        x = conv4 + apply(self.conv7, x)
        x = conv2 + apply(self.conv9, x)
        return conv0 + apply(self.conv11, x)
