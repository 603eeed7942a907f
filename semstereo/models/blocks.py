"""Small building blocks shared by every network part.

The layouts follow the PSMNet / GwcNet code (``convbn``, ``convbn_3d``, ``BasicBlock``): a
convolution without bias followed by batch norm, and residual blocks whose sum is *not*
followed by a ReLU. Each block is an ``nn.Sequential`` of (conv, bn[, relu]) so that a
parameter reads ``<block>.0.weight`` (conv) and ``<block>.1.weight`` (bn); convert.py maps
the official names onto these.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn

from semstereo.errors import ConfigError


def scaled(channels: int, width: float) -> int:
    """``channels`` scaled by the model width multiplier (at least 1)."""
    return max(1, int(round(channels * width)))


def conv_bn(
    in_ch: int, out_ch: int, kernel_size: int, stride: int = 1, padding: int = 0, dilation: int = 1
) -> nn.Sequential:
    """2D conv (no bias) + BN. As PSMNet's ``convbn``: padding = dilation when dilation > 1."""
    pad = dilation if dilation > 1 else padding
    return nn.Sequential(
        nn.Conv2d(in_ch, out_ch, kernel_size, stride, pad, dilation=dilation, bias=False),
        nn.BatchNorm2d(out_ch),
    )


def conv_bn_relu(
    in_ch: int, out_ch: int, kernel_size: int, stride: int = 1, padding: int = 0, dilation: int = 1
) -> nn.Sequential:
    """2D conv (no bias) + BN + ReLU."""
    block = conv_bn(in_ch, out_ch, kernel_size, stride, padding, dilation)
    block.append(nn.ReLU(inplace=True))
    return block


def conv_bn_3d(
    in_ch: int, out_ch: int, kernel_size: int = 3, stride: int = 1, padding: int = 1
) -> nn.Sequential:
    """3D conv (no bias) + BN, PSMNet's ``convbn_3d``."""
    return nn.Sequential(
        nn.Conv3d(in_ch, out_ch, kernel_size, stride, padding, bias=False),
        nn.BatchNorm3d(out_ch),
    )


def conv_bn_relu_3d(
    in_ch: int, out_ch: int, kernel_size: int = 3, stride: int = 1, padding: int = 1
) -> nn.Sequential:
    """3D conv (no bias) + BN + ReLU."""
    block = conv_bn_3d(in_ch, out_ch, kernel_size, stride, padding)
    block.append(nn.ReLU(inplace=True))
    return block


def deconv_bn_3d(in_ch: int, out_ch: int) -> nn.Sequential:
    """Transposed 3D conv 3x3x3 stride 2 (no bias) + BN: doubles D, H and W."""
    return nn.Sequential(
        nn.ConvTranspose3d(in_ch, out_ch, 3, stride=2, padding=1, output_padding=1, bias=False),
        nn.BatchNorm3d(out_ch),
    )


class BasicBlock(nn.Module):
    """Residual block conv-BN-ReLU-conv-BN plus the shortcut, no ReLU after the sum.

    ``x: [B, in_ch, H, W] -> [B, out_ch, H/stride, W/stride]``. A 1x1 conv + BN shortcut
    (``downsample``) is built when the stride or the channel count changes.
    """

    def __init__(
        self, in_ch: int, out_ch: int, stride: int = 1, dilation: int = 1, padding: int = 1
    ) -> None:
        super().__init__()
        self.conv1 = conv_bn_relu(in_ch, out_ch, 3, stride, padding, dilation)
        self.conv2 = conv_bn(out_ch, out_ch, 3, 1, padding, dilation)
        self.downsample: nn.Module | None = None
        if stride != 1 or in_ch != out_ch:
            self.downsample = nn.Sequential(
                nn.Conv2d(in_ch, out_ch, 1, stride, bias=False), nn.BatchNorm2d(out_ch)
            )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        out = self.conv2(self.conv1(x))
        shortcut = x if self.downsample is None else self.downsample(x)
        return out + shortcut


def make_layer(
    in_ch: int, out_ch: int, blocks: int, stride: int = 1, dilation: int = 1
) -> nn.Sequential:
    """``blocks`` BasicBlocks; the first one carries the stride and the channel change."""
    layers = [BasicBlock(in_ch, out_ch, stride, dilation)]
    layers += [BasicBlock(out_ch, out_ch, 1, dilation) for _ in range(blocks - 1)]
    return nn.Sequential(*layers)


def init_weights(module: nn.Module) -> None:
    """PSMNet/GwcNet initialisation: He-normal convs (fan-out), BN weight 1 and bias 0.

    Transposed convolutions keep PyTorch's default, as in the official code.
    """
    for m in module.modules():
        if isinstance(m, nn.Conv2d):
            n = m.kernel_size[0] * m.kernel_size[1] * m.out_channels
            m.weight.data.normal_(0.0, math.sqrt(2.0 / n))
        elif isinstance(m, nn.Conv3d):
            n = m.kernel_size[0] * m.kernel_size[1] * m.kernel_size[2] * m.out_channels
            m.weight.data.normal_(0.0, math.sqrt(2.0 / n))
        elif isinstance(m, (nn.BatchNorm2d, nn.BatchNorm3d)):
            m.weight.data.fill_(1.0)
            m.bias.data.zero_()
        elif isinstance(m, nn.Linear):
            if m.bias is not None:
                m.bias.data.zero_()


def check_divisible(channels: int, groups: int, what: str, key: str) -> None:
    """Raise a ConfigError when ``groups`` does not divide ``channels``."""
    if groups < 1 or channels % groups:
        raise ConfigError(
            f"{what}: {channels} channels cannot be split into {key}={groups} groups. "
            "Choose a model.width that keeps the channel count a multiple of the groups "
            "(for the 320-channel group-wise features and 40 groups: a multiple of 0.125) "
            f"or set {key} to a divisor of {channels}."
        )


def to_channels_last(module: torch.nn.Module) -> torch.nn.Module:
    """Channels-last weights: ``channels_last`` for 4-D ones (2D convs), ``channels_last_3d``
    for 5-D ones (3D convs). ``module.to(memory_format=torch.channels_last)`` alone fails on
    the 3D convolutions every stereo model has ("required rank 4 tensor")."""
    narrow = [
        m.out_channels
        for m in module.modules()
        if isinstance(m, nn.Conv2d) and 1 < m.out_channels < 10
    ]
    on_cpu = all(p.device.type == "cpu" for p in module.parameters())
    if narrow and on_cpu:
        # seen on torch 2.14.1 (oneDNN, x86 CPU): the encoder of a width-0.25 or 0.125 model
        # (8 or 4 channel 2D convs) trained in channels-last corrupts the heap ("double free or
        # corruption") inside the convolution backward at inputs >= 256 px wide; width 0.3125
        # (10 channels) and wider train fine, and so do 1-channel heads and 3D convs of any width
        raise ConfigError(
            f"train.channels_last on a CPU needs 2D convolutions of at least 10 channels; this "
            f"model has {len(narrow)} narrower ones (model.width too small). PyTorch's CPU "
            "kernels crash on them in channels-last; keep the default layout "
            "(train.channels_last=false) or use model.width >= 0.3125"
        )
    formats = {4: torch.channels_last, 5: torch.channels_last_3d}
    with torch.no_grad():
        for param in module.parameters():
            if param.dim() in formats:
                param.data = param.data.contiguous(memory_format=formats[param.dim()])
    return module


# --- the real-time family (MobileNetV2 U-Net networks: FAMNet, after CoEx) ---------------------
# CoEx's ``BasicConv``: a convolution without bias, batch norm and a LeakyReLU of slope 0.01.

LEAKY_SLOPE = 0.01


def conv_bn_lrelu(
    in_ch: int, out_ch: int, kernel_size: int = 3, stride: int = 1, padding: int = 1
) -> nn.Sequential:
    """2D conv (no bias) + BN + LeakyReLU(0.01)."""
    return nn.Sequential(
        nn.Conv2d(in_ch, out_ch, kernel_size, stride, padding, bias=False),
        nn.BatchNorm2d(out_ch),
        nn.LeakyReLU(LEAKY_SLOPE, inplace=True),
    )


def conv_bn_lrelu_3d(
    in_ch: int, out_ch: int, kernel_size: int = 3, stride: int = 1, padding: int = 1
) -> nn.Sequential:
    """3D conv (no bias) + BN + LeakyReLU(0.01)."""
    return nn.Sequential(
        nn.Conv3d(in_ch, out_ch, kernel_size, stride, padding, bias=False),
        nn.BatchNorm3d(out_ch),
        nn.LeakyReLU(LEAKY_SLOPE, inplace=True),
    )


def up_bn_lrelu(in_ch: int, out_ch: int, dims: int = 2) -> nn.Sequential:
    """Transposed conv, kernel 4 stride 2 padding 1 (no bias) + BN + LeakyReLU(0.01).

    Doubles every spatial axis exactly (``n -> 2n``; also D with ``dims=3``). A kernel of 4 is a
    multiple of the stride, so every output position gets the same number of taps (no
    checkerboard), as CoEx's ``Conv2x(deconv=True)``.
    """
    conv = {2: nn.ConvTranspose2d, 3: nn.ConvTranspose3d}[dims]
    norm = {2: nn.BatchNorm2d, 3: nn.BatchNorm3d}[dims]
    return nn.Sequential(
        conv(in_ch, out_ch, 4, stride=2, padding=1, bias=False),
        norm(out_ch),
        nn.LeakyReLU(LEAKY_SLOPE, inplace=True),
    )


def crop_like(x: torch.Tensor, ref: torch.Tensor) -> torch.Tensor:
    """``x`` cut to the trailing spatial size of ``ref`` (2D or 3D): after a stride-2 level
    rounded an odd size up, its doubled output is one larger than the skip it meets."""
    dims = ref.dim() - 2
    index = (...,) + tuple(slice(0, n) for n in ref.shape[-dims:])
    return x[index]


def pad_pair(
    left: torch.Tensor, right: torch.Tensor, stride: int
) -> tuple[torch.Tensor, torch.Tensor, int, tuple[int, int]]:
    """Check a stereo pair and pad both views to multiples of ``stride``.

    Args:
        left, right: ``[B, 3, H, W]`` of one shape (else ValueError naming both shapes).
        stride: the network's total downsampling; the padded size is a multiple of it.

    Returns ``(left, right, top, (Hp, Wp))``: the views padded with zeros at the top and the
    right, as the official PSMNet / GwcNet KITTI test code pads, the rows added at the top,
    and the padded size. An output ``[..., Hp, Wp]`` is cropped back with ``[..., top:, :W]``.
    The sizes are integer ceilings, so a graph capture keeps them exact at every input size.
    """
    if left.dim() != 4 or left.shape != right.shape or left.shape[1] != 3:
        raise ValueError(
            f"left and right must both be [B, 3, H, W], got {tuple(left.shape)} and "
            f"{tuple(right.shape)}"
        )
    h, w = left.shape[-2:]
    hp, wp = (h + stride - 1) // stride * stride, (w + stride - 1) // stride * stride
    top, right_pad = hp - h, wp - w
    if top or right_pad:
        left = F.pad(left, (0, right_pad, top, 0))
        right = F.pad(right, (0, right_pad, top, 0))
    return left, right, top, (hp, wp)
