"""Image-guided full-resolution disparity refinement (StereoNet's refinement, with a warp error).

A network that matches at 1/4 resolution cannot place a structure narrower than four pixels
(a pole, a sign post): its disparity is spread over the background's in the quarter cost
volume, and no upsampling of the quarter disparity brings it back. StereoNet (Khamis et al.,
ECCV 2018, section 3.3) restores such detail with a small residual network at full resolution
that sees the colour image: the upsampled disparity and the left image, a 3x3 convolution,
residual blocks of dilated 3x3 convolutions (dilations 1, 2, 4, 8, 1, 1) with batch norm and
leaky ReLU (slope 0.2), and a 3x3 convolution to one channel, the disparity residual;
the refined disparity is ``relu(d + residual)``.

One input is added here (StereoDRNet, Chabra et al., CVPR 2019, feeds its refinement the same
kind of evidence): the **warp error** ``|I_l - W(I_r, d)|`` (mean over the colour channels),
where ``W`` samples the right image at ``x - d``. Where the coarse disparity is wrong, for
example on a pole that was given the background's disparity, the warped right image does not
match the left one and the error marks the place; from the image alone the network could only
guess. The disparity that feeds the warp is detached: the error is evidence for the network,
not a second photometric loss. ``warp_error: false`` gives StereoNet's inputs exactly.

StereoNet uses 32 channels and does not spell out the inner layers of a residual block; here
a block is one dilated 3x3 convolution, batch norm and leaky ReLU with the identity skip. The
channel count is a parameter because at full resolution it sets the cost (the demo model uses
16).

Shapes: ``disp`` [B, 1, H, W] in pixels at full resolution; ``left``, ``right`` [B, 3, H, W]
normalised images (the network's inputs); output [B, 1, H, W] in pixels, >= 0.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
import torch.nn.functional as F
from torch import nn

from semstereo.errors import ConfigError

STEREONET_DILATIONS = (1, 2, 4, 8, 1, 1)


def warp_right_to_left(right: torch.Tensor, disp: torch.Tensor) -> torch.Tensor:
    """The right image sampled at ``(x - d, y)`` for every left pixel (bilinear, zeros outside).

    ``right`` [B, C, H, W], ``disp`` [B, 1, H, W] in pixels -> [B, C, H, W].
    """
    b, _, h, w = right.shape
    xs = torch.arange(w, device=right.device, dtype=right.dtype).view(1, 1, w).expand(b, h, w)
    ys = torch.arange(h, device=right.device, dtype=right.dtype).view(1, h, 1).expand(b, h, w)
    x_src = xs - disp[:, 0]
    # grid_sample's normalised coordinates with align_corners=True: -1 and 1 are the centres
    # of the first and the last pixel
    grid = torch.stack(
        (2.0 * x_src / max(w - 1, 1) - 1.0, 2.0 * ys / max(h - 1, 1) - 1.0), dim=-1
    )  # [B, H, W, 2]
    return F.grid_sample(right, grid, mode="bilinear", padding_mode="zeros", align_corners=True)


class ResidualDilatedBlock(nn.Module):
    """x + lrelu(bn(conv3x3_dilated(x))): one of StereoNet's refinement blocks."""

    def __init__(self, channels: int, dilation: int) -> None:
        super().__init__()
        self.conv = nn.Conv2d(
            channels, channels, 3, padding=dilation, dilation=dilation, bias=False
        )
        self.bn = nn.BatchNorm2d(channels)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return x + F.leaky_relu(self.bn(self.conv(x)), 0.2)


class ImageGuidedRefinement(nn.Module):
    """Full-resolution residual refinement of a disparity from the left image (module
    docstring).

    Args:
        max_disp: the network's disparity range; the disparity input is divided by it so the
            network sees values in [0, 1] whatever the range.
        channels: feature channels of the residual blocks (StereoNet: 32).
        dilations: one residual block per entry (StereoNet: 1, 2, 4, 8, 1, 1).
        warp_error: also feed ``|I_l - W(I_r, d)|`` (see the module docstring).
    """

    def __init__(
        self,
        *,
        max_disp: int,
        channels: int = 32,
        dilations: Sequence[int] = STEREONET_DILATIONS,
        warp_error: bool = True,
    ) -> None:
        super().__init__()
        if channels < 1:
            raise ConfigError(f"model.refinement.channels must be positive, got {channels}")
        if not dilations or any(int(d) < 1 for d in dilations):
            raise ConfigError(
                f"model.refinement.dilations must be a non-empty list of positive integers, "
                f"got {list(dilations)}"
            )
        self.max_disp = float(max_disp)
        self.warp_error = bool(warp_error)
        in_ch = 1 + 3 + (1 if self.warp_error else 0)
        self.stem = nn.Sequential(
            nn.Conv2d(in_ch, channels, 3, padding=1, bias=False),
            nn.BatchNorm2d(channels),
            nn.LeakyReLU(0.2),
        )
        self.blocks = nn.Sequential(*(ResidualDilatedBlock(channels, int(d)) for d in dilations))
        self.out = nn.Conv2d(channels, 1, 3, padding=1)

    def reset_last_layer(self) -> None:
        """Zero the last convolution: an untrained refinement returns its input disparity."""
        nn.init.zeros_(self.out.weight)
        nn.init.zeros_(self.out.bias)

    def forward(self, disp: torch.Tensor, left: torch.Tensor, right: torch.Tensor) -> torch.Tensor:
        inputs = [disp / self.max_disp, left]
        if self.warp_error:
            warped = warp_right_to_left(right, disp.detach())
            inputs.append((left - warped).abs().mean(1, keepdim=True))  # [B, 1, H, W]
        residual = self.out(self.blocks(self.stem(torch.cat(inputs, 1))))
        return F.relu(disp + residual)
