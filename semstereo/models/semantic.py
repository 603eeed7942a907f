"""SGNet's semantic branch (section 3.2, Fig. 1).

It starts from the shared shallow layers (the 1/4-resolution output of ``layer2``) and has its
own high-level layers: two residual blocks of 256 channels, a pyramid pooling module
(PSPNet's: adaptive average pooling to ``pool_sizes`` bins, 1x1 conv + ReLU to C/4 channels,
bilinear back, concatenated with the input; no batch norm on the pooled bins, which would
fail on a 1x1 bin with a batch of one), a 3x3 conv-BN-ReLU fusing them back to C channels
(the *semantic features* that the confidence module correlates) and a 1x1 classifier to K
logits.

``quarter [B, 64, H/4, W/4] -> (logits [B, K, H/4, W/4], features [B, C, H/4, W/4])``; the
assembly upsamples the logits bilinearly to ``[B, K, H, W]``. The paper gives no pooling
sizes; ``(1, 2, 3, 6)`` are PSPNet's and adaptive pooling accepts any input size.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from semstereo.errors import ConfigError
from semstereo.models.blocks import BasicBlock, conv_bn_relu
from semstereo.models.tracing import adaptive_avg_pool2d


class PyramidPooling(nn.Module):
    """PSPNet pyramid pooling: ``[B, C, H, W] -> [B, C + n * C/4, H, W]``."""

    def __init__(self, channels: int, pool_sizes: list[int] | tuple[int, ...]) -> None:
        super().__init__()
        if not pool_sizes or min(pool_sizes) < 1:
            raise ConfigError(f"model.semantic.pool_sizes must be >= 1, got {pool_sizes}")
        self.pool_sizes = [int(s) for s in pool_sizes]
        branch = max(1, channels // 4)
        self.branches = nn.ModuleList(
            nn.Sequential(nn.Conv2d(channels, branch, 1), nn.ReLU(inplace=True))
            for _ in self.pool_sizes
        )
        self.out_channels = channels + branch * len(self.pool_sizes)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        h, w = x.shape[-2:]
        outs = [x]
        for size, conv in zip(self.pool_sizes, self.branches):
            pooled = conv(adaptive_avg_pool2d(x, size))
            outs.append(F.interpolate(pooled, (h, w), mode="bilinear", align_corners=False))
        return torch.cat(outs, 1)


class SemanticBranch(nn.Module):
    """Two residual blocks, pyramid pooling, fusion and classifier (SGNet section 3.2).

    Args:
        in_channels: channels of the shared ``layer2`` output (64 at width 1).
        channels: width of the branch (256 in SGNet).
        pool_sizes: pyramid pooling bins.
        num_classes: K, the size of the label set.
    """

    def __init__(
        self,
        in_channels: int,
        channels: int = 256,
        pool_sizes: list[int] | tuple[int, ...] = (1, 2, 3, 6),
        num_classes: int = 19,
    ) -> None:
        super().__init__()
        if num_classes < 1:
            raise ConfigError(f"the semantic branch needs at least one class, got {num_classes}")
        self.num_classes = num_classes
        self.feature_channels = channels
        self.blocks = nn.Sequential(
            BasicBlock(in_channels, channels), BasicBlock(channels, channels)
        )
        self.ppm = PyramidPooling(channels, pool_sizes)
        self.fuse = conv_bn_relu(self.ppm.out_channels, channels, 3, 1, 1)
        self.classifier = nn.Conv2d(channels, num_classes, 1)

    def forward(
        self, quarter: torch.Tensor, with_logits: bool = True
    ) -> tuple[torch.Tensor | None, torch.Tensor]:
        """``(logits [B, K, H/4, W/4], features [B, C, H/4, W/4])``; with ``with_logits=False``
        the classifier is skipped and the logits are None (the right view: the confidence
        module correlates features, and no loss reads right-view logits)."""
        features = self.fuse(self.ppm(self.blocks(quarter)))  # [B, C, H/4, W/4]
        return (self.classifier(features) if with_logits else None), features
