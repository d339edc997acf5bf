"""Convolution building blocks shared by every stage of the network.

All blocks are ``nn.Sequential`` so that parameter names stay ``<block>.0`` (convolution),
``<block>.1`` (batch norm), which keeps our checkpoints interchangeable with the official ones.
"""

from __future__ import annotations

import contextlib

import torch
from torch import nn


def conv_bn(in_planes: int, out_planes: int, kernel: int, stride: int = 1, dilation: int = 1,
            act: str | None = "relu", bias: bool = False) -> nn.Sequential:
    """2D convolution + batch norm (+ activation). ``padding`` keeps the size (``dilation``-aware).

    ``act`` is ``"relu"``, ``"lrelu"`` (slope 0.1) or ``None``.
    """
    pad = dilation * (kernel // 2)
    layers: list[nn.Module] = [
        nn.Conv2d(in_planes, out_planes, kernel, stride=stride, padding=pad, dilation=dilation, bias=bias),
        nn.BatchNorm2d(out_planes),
    ]
    if act is not None:
        layers.append(_activation(act))
    return nn.Sequential(*layers)


def conv_bn_3d(in_planes: int, out_planes: int, stride: int = 1) -> nn.Sequential:
    """3x3x3 convolution + batch norm + leaky ReLU over (samples, H, W).

    ``stride`` applies to H and W only: the sample axis is never subsampled since it holds only
    a handful of disparity candidates.
    """
    return nn.Sequential(
        nn.Conv3d(in_planes, out_planes, 3, stride=(1, stride, stride), padding=1, bias=False),
        nn.BatchNorm3d(out_planes),
        _activation("lrelu"),
    )


def conv_relu(in_planes: int, out_planes: int, kernel: int) -> nn.Sequential:
    """Biased 2D convolution followed by ReLU (keeps disparities non-negative).

    Initialised as the identity (centre tap 1 on matching channels, bias 0): with a random
    start, a 1-channel filter over non-negative disparities has an even chance of a negative
    response everywhere, a dead ReLU that would never train.
    """
    conv = nn.Conv2d(in_planes, out_planes, kernel, padding=kernel // 2, bias=True)
    with torch.no_grad():
        conv.weight.zero_()
        conv.bias.zero_()
        for c in range(min(in_planes, out_planes)):
            conv.weight[c, c, kernel // 2, kernel // 2] = 1.0
    return nn.Sequential(conv, nn.ReLU(inplace=True))


def _activation(name: str) -> nn.Module:
    if name == "relu":
        return nn.ReLU(inplace=True)
    if name == "lrelu":
        return nn.LeakyReLU(0.1, inplace=True)
    raise ValueError(f"unknown activation {name!r}")


def _deconv_bn_3d(in_planes: int, out_planes: int) -> nn.Sequential:
    """Transposed 3D convolution doubling H and W (not the sample axis), + batch norm."""
    return nn.Sequential(
        nn.ConvTranspose3d(in_planes, out_planes, 3, stride=(1, 2, 2), padding=1,
                           output_padding=(0, 1, 1), bias=False),
        nn.BatchNorm3d(out_planes),
    )


class Hourglass3d(nn.Module):
    """3D encoder-decoder over a (B, C, S, H, W) sample volume, returning (B, S, H, W) logits.

    Three stride-2 stages (H and W must be multiples of 8) with residual skips, then a
    two-layer head to one channel.  ``output_skip`` adds the hourglass input to the last decoder
    stage (used by the cost aggregator, not by the range predictor heads).
    """

    def __init__(self, planes: int = 16, output_skip: bool = False) -> None:
        super().__init__()
        self.output_skip = output_skip
        self.conv1 = conv_bn_3d(planes, planes * 2, stride=2)
        self.conv2 = conv_bn_3d(planes * 2, planes * 2)
        self.conv1_1 = conv_bn_3d(planes * 2, planes * 4, stride=2)
        self.conv2_1 = conv_bn_3d(planes * 4, planes * 4)
        self.conv3 = conv_bn_3d(planes * 4, planes * 8, stride=2)
        self.conv4 = conv_bn_3d(planes * 8, planes * 8)
        self.conv5 = _deconv_bn_3d(planes * 8, planes * 4)
        self.conv6 = _deconv_bn_3d(planes * 4, planes * 2)
        self.conv7 = _deconv_bn_3d(planes * 2, planes)
        self.last_conv3d_layer = nn.Sequential(
            conv_bn_3d(planes, planes * 2),
            nn.Conv3d(planes * 2, 1, 3, padding=1, bias=False),
        )
        init_weights(self)

    def forward(self, volume: torch.Tensor) -> torch.Tensor:
        """Map a (B, C, S, H, W) volume to (B, S, H, W) matching logits."""
        down1 = self.conv1(volume)
        down1 = self.conv2(down1) + down1
        down2 = self.conv1_1(down1)
        down2 = self.conv2_1(down2) + down2
        down3 = self.conv3(down2)
        down3 = self.conv4(down3) + down3
        up = self.conv5(down3) + down2
        up = self.conv6(up) + down1
        up = self.conv7(up)
        if self.output_skip:
            up = up + volume
        return self.last_conv3d_layer(up).squeeze(1)


def soft_argmax(logits: torch.Tensor, samples: torch.Tensor, dim: int = 1) -> torch.Tensor:
    """Expected sample value under ``softmax(logits)`` along ``dim`` (paper eq. 1), keepdim.

    Computed in float32 whatever the logits' type: under bfloat16 autocast (CPU training) an
    8-bit mantissa cannot hold a disparity to a pixel.  A no-op for float32 inputs.
    """
    return torch.sum(torch.softmax(logits.float(), dim=dim) * samples.float(), dim=dim, keepdim=True)


def full_precision(reference: torch.Tensor) -> contextlib.AbstractContextManager:
    """A context that switches autocast off on ``reference``'s device, if it is on.

    Wraps the convolutions that map a disparity to a disparity, so that mixed-precision
    training keeps disparities in float32 (bfloat16 steps by a whole pixel above 128).
    """
    device = reference.device.type
    if torch.is_autocast_enabled(device):
        return torch.autocast(device, enabled=False)
    return contextlib.nullcontext()


def init_weights(module: nn.Module) -> None:
    """He-normal convolutions (fan-out) and unit batch norms, as the official training used."""
    for m in module.modules():
        if isinstance(m, (nn.Conv2d, nn.Conv3d)):
            fan_out = m.out_channels
            for k in m.kernel_size:
                fan_out *= k
            nn.init.normal_(m.weight, 0.0, (2.0 / fan_out) ** 0.5)
        elif isinstance(m, (nn.BatchNorm2d, nn.BatchNorm3d)):
            nn.init.ones_(m.weight)
            nn.init.zeros_(m.bias)
