"""FACV as FAMNet builds it (section 3.1, Fig. 3) on the MobileNetV2 U-Net pyramid.

This is the FACV of the real-time network (:class:`semstereo.models.realtime.FAMNet`): it reads
the U-Net decoder's 1/2, 1/4 and 1/8 maps and feeds MAA. It is a different module from
``models/facv.py`` (the registered cost volume ``facv``), which is a looser reading of the same
section transplanted onto GwcNet's 320-channel features and stacked hourglasses for the
cost-volume ablation; both stay, under different names.

FAMNet describes FACV in prose with three equations and gives no layer sizes. Our reading
(sizes at width 1; ``h, w = H/4, W/4``, ``D = max_disp / 4``):

1. **Matching features** (not in the paper; CoEx's ``AttentionCostVolume``): both views'
   1/4 maps through a 3x3 conv-BN-LeakyReLU and a 1x1 conv to ``C_m = groups x
   group_channels`` (8 x 6 = 48) channels, and a 1x1 conv of those to ``C_c`` (8) compressed
   features for the concatenation volume.
2. **Multi-modal similarity** (the C_global, C_gwc and C_concatenate equations): the full
   correlation over all ``C_m`` channels (1 channel), the group-wise correlation with
   ``groups`` groups (the 1/(N_c/N_g) mean of its equation) and the concatenation volume of the
   compressed features (2 ``C_c``): ``1 + G + 2 C_c`` channels, kept as two buffers, the
   correlations ``[B, 1 + G, D, h, w]`` and the concatenation ``[B, 2 C_c, D, h, w]``, which
   the gate weights apart. The correlations read the matching features scaled to unit L2
   norm per pixel (CoEx's cosine correlation) times ``sqrt(C_m)``, so the full correlation
   is the cosine similarity in [-1, 1] and the group-wise ones average to it.
3. **Cross-scale attention pyramid** ("a feature pyramid built from 1/2-, 1/4- and
   1/8-resolution maps to generate adaptive attention maps via operations of upsampling and
   convolution"): the left view's 1/2 map by a stride-2 3x3 conv-BN-LeakyReLU, its 1/4 map by
   a 1x1 one and its 1/8 map by a 1x1 one upsampled bilinearly, ``P`` (16) channels each,
   concatenated: ``pyramid [B, 3P, h, w]``. Three heads read it (the paper's "multi-head
   attention system ... implemented efficiently using separable convolutions and channel
   shuffling"): a shared depthwise 3x3 conv-BN-LeakyReLU, then one pointwise 1x1 conv per
   head, which together are a depthwise-separable 3x3 conv per head. Each pointwise conv
   reads every channel of the three scales, so a channel shuffle (which only matters between
   *grouped* pointwise convs) would change nothing.

   * the **attention gate** ("dynamically weights the contributions from different similarity
     computations (correlation vs. concatenation) at each spatial location"): sigmoid,
     ``a [B, 1, 1, h, w]``; the correlation channels are multiplied by ``a``, the
     concatenation channels by ``1 - a`` (the paper's "learnable parameters ... based on image
     content": correlation where texture is rich, concatenation in smooth areas);
   * the **cross-scale spatial attention** ("identifies important image regions (e.g. object
     boundaries)"): sigmoid, ``A_s [B, 1, 1, h, w]``, applied as
     ``V <- A_s V + V`` (the residual form of FAMNet's own attention equations, section 3.2);
   * the **top-down** half of the channel reweighting (below).
4. **Fusion** ("concatenated along the channel dimension and then fused using convolutional
   layers"): two 1x1x1 conv-BN-LeakyReLU, to ``C_f`` (8) channels and ``C_f`` to ``C_f``: a
   per-voxel fusion of the modalities; aggregating over neighbouring voxels is MAA's work.
   (A 3x3x3 conv at 1/4 resolution costs about as much on a CPU as a whole MAA level, forward
   and above all backward, whatever its FLOPs: narrow 3D convs are bound by memory traffic.)
   The gate and the first 1x1x1 conv are computed together: the conv has no bias, so
   ``conv(cat(a corr, (1 - a) concat)) = lerp(conv_concat(concat), conv_corr(corr), a)``,
   which weights ``C_f`` channels instead of the raw volume's ``1 + G + 2 C_c``.
5. **Disparity attention** ("attention weights along the disparity dimension to emphasize
   likely matching positions", "dynamic recalibration under local disparity cues"): a
   (3, 1, 1) conv of the fused volume over each pixel's neighbouring disparities, to 1
   channel, + sigmoid, ``A_d [B, 1, D, h, w]``; ``V <- A_d V + V``. (Computed as a 1x1 2D
   conv to 3 channels and shifts along D, plane_convs.py: ``conv3d`` runs this kernel about
   4x slower forward and backward on a CPU.)
6. **Channel-wise reweighting** ("hierarchical channel attention ... aggregates information
   across different receptive fields ... a gated mechanism that combines both bottom-up
   (feature-driven) and top-down (task-driven) signals"): bottom-up, a shared MLP (reduction
   ``reduction``, LeakyReLU) on the global average and the global max of ``V`` (SE / CBAM),
   one value per channel ``[B, C_f]``; top-down, a 1x1 conv of the image pyramid, one value
   per channel and pixel ``[B, C_f, h, w]`` (CoEx's guided cost excitation);
   ``V <- V sigmoid(bottom_up + top_down)``. The two are the "different receptive fields":
   the whole volume, and each pixel.

The order fusion (with the gate) -> spatial -> disparity -> channel follows the overview
paragraph of section 3.1. Output ``V [B, C_f, D, h, w]`` for MAA; the matching features of
both views are returned too (extras ``match_left``, ``match_right``, ``[B, C_m, h, w]``, before
the normalisation), for SGNet's confidence module. The volume builders are cost_volumes.py's:
the fast in-place kernels eagerly, plain traceable ops while the model is exported.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn

from semstereo.errors import ConfigError
from semstereo.models.blocks import LEAKY_SLOPE, conv_bn_lrelu, conv_bn_lrelu_3d, scaled
from semstereo.models.cost_volumes import build_concat_volume, build_volume
from semstereo.models.plane_convs import disparity_conv3d


class FAMNetFACV(nn.Module):
    """FAMNet's FACV (section 3.1), as read in the module docstring.

    ``(left maps, right maps, D) -> (V [B, C_f, D, h, w], {"match_left", "match_right"})``;
    the maps are the U-Net's dicts (left: ``half``, ``quarter``, ``eighth``; right:
    ``quarter``).

    Args:
        quarter_channels, half_channels, eighth_channels: channels of the U-Net maps.
        groups: G, groups of the group-wise correlation (8).
        group_channels: matching channels per group (6; ``C_m = G x group_channels``).
        concat_channels: C_c, compressed features per view of the concatenation volume (8).
        channels: C_f, channels of the fused volume (8).
        pyramid_channels: P, channels of each level of the attention pyramid (16).
        reduction: MLP reduction of the bottom-up channel attention (4).
        All channel counts are at width 1 and are scaled by ``width``.
    """

    def __init__(
        self,
        *,
        quarter_channels: int,
        half_channels: int,
        eighth_channels: int,
        groups: int = 8,
        group_channels: int = 6,
        concat_channels: int = 8,
        channels: int = 8,
        pyramid_channels: int = 16,
        reduction: int = 4,
        width: float = 1.0,
    ) -> None:
        super().__init__()
        if groups < 1 or reduction < 1:
            raise ConfigError(
                f"FAMNet's FACV needs groups >= 1 and reduction >= 1, got groups={groups}, "
                f"reduction={reduction}"
            )
        self.groups = int(groups)
        self.match_channels = self.groups * scaled(group_channels, width)
        self.concat_channels = scaled(concat_channels, width)
        self.out_channels = scaled(channels, width)
        self.corr_channels = 1 + self.groups
        p = scaled(pyramid_channels, width)
        c_m, c_f = self.match_channels, self.out_channels

        self.project = conv_bn_lrelu(quarter_channels, c_m)
        self.match = nn.Conv2d(c_m, c_m, 1)
        self.compress = nn.Conv2d(c_m, self.concat_channels, 1)

        self.pyr_half = conv_bn_lrelu(half_channels, p, 3, 2, 1)
        self.pyr_quarter = conv_bn_lrelu(quarter_channels, p, 1, 1, 0)
        self.pyr_eighth = conv_bn_lrelu(eighth_channels, p, 1, 1, 0)
        # the attention heads: a shared depthwise 3x3 conv, then one pointwise conv per head
        self.depthwise = nn.Sequential(
            nn.Conv2d(3 * p, 3 * p, 3, 1, 1, groups=3 * p, bias=False),
            nn.BatchNorm2d(3 * p),
            nn.LeakyReLU(LEAKY_SLOPE, inplace=True),
        )
        self.gate = nn.Conv2d(3 * p, 1, 1)
        self.spatial = nn.Conv2d(3 * p, 1, 1)
        self.top_down = nn.Conv2d(3 * p, c_f, 1)

        # the fusion's first 1x1x1 conv, split by the gate's two inputs (see forward)
        self.fuse_corr = nn.Conv3d(self.corr_channels, c_f, 1, bias=False)
        self.fuse_concat = nn.Conv3d(2 * self.concat_channels, c_f, 1, bias=False)
        self.fuse = nn.Sequential(
            nn.BatchNorm3d(c_f),
            nn.LeakyReLU(LEAKY_SLOPE, inplace=True),
            conv_bn_lrelu_3d(c_f, c_f, 1, 1, 0),
        )
        self.disparity = nn.Conv3d(c_f, 1, (3, 1, 1), 1, (1, 0, 0))
        hidden = max(1, c_f // reduction)
        self.bottom_up = nn.Sequential(
            nn.Linear(c_f, hidden), nn.LeakyReLU(LEAKY_SLOPE, inplace=True), nn.Linear(hidden, c_f)
        )

    def similarity(
        self,
        match_left: torch.Tensor,
        match_right: torch.Tensor,
        concat_left: torch.Tensor,
        concat_right: torch.Tensor,
        num_disparities: int,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """The multi-modal volume as two buffers: the correlations ``[B, 1 + G, D, h, w]`` (full,
        then group-wise, of the normalised matching features) and the concatenation volume
        ``[B, 2 C_c, D, h, w]`` (kept apart: the gate weights them differently)."""
        scale = math.sqrt(match_left.shape[1])
        ml = F.normalize(match_left, dim=1, eps=1e-6) * scale
        mr = F.normalize(match_right, dim=1, eps=1e-6) * scale
        corr = build_volume([("gwc", ml, mr, 1), ("gwc", ml, mr, self.groups)], num_disparities)
        return corr, build_concat_volume(concat_left, concat_right, num_disparities)

    def pyramid(self, left: dict[str, torch.Tensor]) -> torch.Tensor:
        """The left view's cross-scale pyramid ``[B, 3P, h, w]`` from its 1/2, 1/4, 1/8 maps."""
        quarter = left["quarter"]
        h, w = quarter.shape[-2:]
        eighth = F.interpolate(
            self.pyr_eighth(left["eighth"]), (h, w), mode="bilinear", align_corners=False
        )
        return torch.cat((self.pyr_half(left["half"]), self.pyr_quarter(quarter), eighth), 1)

    def forward(
        self,
        left: dict[str, torch.Tensor],
        right: dict[str, torch.Tensor],
        num_disparities: int,
    ) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        b = left["quarter"].shape[0]
        # both views' matching features in one batch
        match = self.match(self.project(torch.cat((left["quarter"], right["quarter"]), 0)))
        concat = self.compress(match)
        corr, concat_volume = self.similarity(
            match[:b], match[b:], concat[:b], concat[b:], num_disparities
        )  # [B, 1 + G, D, h, w], [B, 2Cc, D, h, w]

        heads = self.depthwise(self.pyramid(left))  # [B, 3P, h, w]
        a = torch.sigmoid(self.gate(heads)).unsqueeze(2)  # [B, 1, 1, h, w]
        # the fusion's 1x1x1 conv is linear and has no bias, so conv(cat(a corr, (1 - a) concat))
        # = a conv_corr(corr) + (1 - a) conv_concat(concat): the gate weights C_f channels
        # instead of the 1 + G + 2Cc of the raw volume, and no weighted copy is made
        fused = torch.lerp(self.fuse_concat(concat_volume), self.fuse_corr(corr), a)
        fused = self.fuse(fused)  # [B, C_f, D, h, w]

        # A V + V written (1 + A) V: one pass over the volume
        spatial = torch.sigmoid(self.spatial(heads)).unsqueeze(2)  # [B, 1, 1, h, w]
        fused = fused * (1 + spatial)
        disparity = torch.sigmoid(disparity_conv3d(fused, self.disparity))  # [B, 1, D, h, w]
        fused = fused * (1 + disparity)

        bottom_up = self.bottom_up(fused.mean((2, 3, 4))) + self.bottom_up(fused.amax((2, 3, 4)))
        top_down = self.top_down(heads)  # [B, C_f, h, w]
        gate = torch.sigmoid(bottom_up[:, :, None, None, None] + top_down.unsqueeze(2))
        return fused * gate, {"match_left": match[:b], "match_right": match[b:]}
