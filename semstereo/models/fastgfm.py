"""Fast-GFM, DFMNet's real-time network (DFMNet paper, section 3.2, Fig. 5): our assembly.

::

    left, right [B, 3, H, W]   (padded at the top and the right to a multiple of 32)
      -> GFMFeatures (MobileNetV2 + SE, 5 stages, FPN fusion)   gwc / concat, 1/4
      -> compact CFV (cfv.py)                                   [B, 2N, D, H/4, W/4]
         + its guide cost                                       [B, 1, D, H/4, W/4]
      -> 3D aggregation: conv stem + 2 GwcNet hourglasses + head [B, 1, D, H/4, W/4]
      -> top-24 regression over the D = max_disp/4 candidates    [B, 1, H/4, W/4], 1/4 px
      -> x 4 and upsampling to full resolution                   disp [B, 1, H, W], px

What the paper fixes and what is chosen here:

* "regress the disparity at 1/4 resolution and then upsample" (3.2.2), with Top-K, K = 24
  (section 4.5): the softmax over the 24 largest of the ``D`` quarter-resolution costs of a
  pixel, their weighted candidate index, times 4. ``upsampling="bilinear"`` (the paper names
  no method) brings it to full resolution; ``upsampling="convex"`` uses FAMNet's convex
  "superpixel" upsampling instead (upsampling.py; not in the paper), its weights predicted
  from the GFM features' 1/4 (``quarter``, 32 ch) and 1/2 (``half``, 16 ch) maps.
* Two hourglasses in the aggregation (section 4.6, Table 5). Each is GwcNet's; before them
  the GwcNet stem (``dres0``, ``dres1``); one head after the last (Eq. 11 supervises only the
  final output ``d_Fast`` and the guide ``d_cgw``, so no intermediate head is built).
* "Compact guide weights" (Eq. 11): DFMNet's CFV with every width cut: 20 groups over the 160
  GFM channels (8 channels a group, as DFMNet's 40 over 320), N = 16 concatenation channels
  (DFMNet: 32), 16-channel guide convs (32) and no guide hourglass (ACVNet/DFMNet: 1), and
  16-channel aggregation (GwcNet: 32). The paper's text gives none of these numbers.
* The guide cost goes through the same top-24 regression and upsampling: ``guide`` in
  ``disp_preds`` during training (``d_cgw`` of Eq. 11).

Output contract (as :class:`~semstereo.models.stereo_net.StereoNet`): ``disp`` [B, 1, H, W]
(pixels, left view) and ``disp_preds`` {name: [B, 1, H, W]}: ``disp_fast`` and ``guide`` in
training, ``disp_fast`` in eval; in eval mode also ``disp_confidence`` [B, 1, H, W] in [0, 1]:
the mass of the final top-k distribution within +-1 px of its disparity, i.e. a radius of 1/4
of a quarter-resolution candidate (as FAMNet's, models/realtime.py), upsampled as the
disparity is (bilinear or convex: both keep it in [0, 1]). Attributes ``head_names``,
``final_name``, ``guide_name``, ``stride``, ``max_disp``, ``num_classes`` (0: no semantic
branch).
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn

from semstereo.errors import ConfigError
from semstereo.models.aggregation import GwcNetHourglass, _Aggregation
from semstereo.models.blocks import conv_bn_relu_3d, init_weights, pad_pair, scaled
from semstereo.models.cfv import CFVolume
from semstereo.models.gfm_features import GFMFeatures
from semstereo.models.regression import TopKRegression, expectation, window_mass
from semstereo.models.upsampling import FACTOR, ConvexUpsampling, convex_upsample

STRIDE = 32  # the GFM features' 1/32 stage (and the hourglasses' two halvings of 1/4)
UPSAMPLINGS = ("bilinear", "convex")
# +-1 px at full resolution, in the units of the 1/4-resolution candidates (4 px apart)
CONFIDENCE_RADIUS = 1.0 / FACTOR


class FastGFMAggregation(_Aggregation):
    """GwcNet's stem and ``num_hourglasses`` GwcNet hourglasses with one head on the last.

    ``volume [B, C_in, D, H, W] -> [cost]``, ``cost [B, 1, D, H, W]`` (``D``, ``H``, ``W``
    multiples of 4). ``confidence`` (SGNet's module, when given) multiplies that cost.
    """

    def __init__(
        self, in_channels: int, channels: int = 16, num_hourglasses: int = 2, **unused: object
    ) -> None:
        super().__init__(in_channels, channels, align_corners=False)
        if num_hourglasses < 0:
            raise ConfigError(f"Fast-GFM num_hourglasses must be >= 0, got {num_hourglasses}")
        self.hourglasses = nn.ModuleList(GwcNetHourglass(channels) for _ in range(num_hourglasses))
        self.head = nn.Sequential(
            conv_bn_relu_3d(channels, channels, 3, 1, 1),
            nn.Conv3d(channels, 1, 3, 1, 1, bias=False),
        )
        self.head_names = ["disp_fast"]
        self.confidence_head = 0

    def forward(
        self, volume: torch.Tensor, confidence: torch.Tensor | None = None, final_only: bool = False
    ) -> list[torch.Tensor]:
        cost0 = self.dres0(volume)
        out = self.dres1(cost0) + cost0
        for hourglass in self.hourglasses:
            out = hourglass(out)
        return [self._apply_confidence(0, self.head(out), confidence)]


class FastGFM(nn.Module):
    """Fast-GFM (DFMNet paper section 3.2), as described in the module docstring.

    Keyword args (channel counts at width 1, scaled by ``width``):
        max_disp: disparity range in pixels, a multiple of 4 (192).
        width: channel multiplier (1.0 = the widths above; tests use 0.125-0.25).
        groups: CFV's group-wise correlation groups (20; a multiple of 5 dividing the 160
            ``gwc`` channels x width).
        concat_channels: N of CFV's concatenation volume (16).
        guide_channels: CFV's guide 3D convs (16).
        guide_hourglasses: hourglasses in CFV's guide branch (0).
        channels: the aggregation's 3D channels (16).
        num_hourglasses: hourglasses of the aggregation (2, the paper's; 0 allowed).
        topk: candidates of the top-k regression (24, the paper's K).
        upsampling: how the 1/4 disparity reaches full resolution: ``bilinear`` or
            ``convex`` (FAMNet's superpixel weights from the 1/4 and 1/2 features).
        se_reduction, dilations: of the GFM blocks (gfm_features.py).
        feature_modulation: ``none`` | ``dfm`` on the fused 1/4 features (not in the paper;
            ``modulation_args`` its keywords).
    """

    def __init__(
        self,
        *,
        max_disp: int = 192,
        width: float = 1.0,
        groups: int = 20,
        concat_channels: int = 16,
        guide_channels: int = 16,
        guide_hourglasses: int = 0,
        channels: int = 16,
        num_hourglasses: int = 2,
        topk: int = 24,
        upsampling: str = "bilinear",
        se_reduction: int = 16,
        dilations: tuple[int, ...] | list[int] = (1, 1, 1, 2, 2),
        feature_modulation: str = "none",
        modulation_args: dict | None = None,
    ) -> None:
        super().__init__()
        if max_disp <= 0 or max_disp % 4:
            raise ConfigError(f"model.max_disp must be a positive multiple of 4, got {max_disp}")
        if width <= 0:
            raise ConfigError(f"model.width must be positive, got {width}")
        if upsampling not in UPSAMPLINGS:
            raise ConfigError(
                f"Fast-GFM upsampling {upsampling!r} is not available; valid: "
                f"{', '.join(UPSAMPLINGS)}"
            )
        self.max_disp = int(max_disp)
        self.num_disparities = self.max_disp // 4
        self.stride = STRIDE
        self.num_classes = 0
        self.upsampling = upsampling

        self.features = GFMFeatures(
            width=width,
            concat_channels=scaled(concat_channels, width),
            se_reduction=se_reduction,
            dilations=dilations,
            modulation=feature_modulation,
            modulation_args=modulation_args,
        )
        self.cost_volume = CFVolume(
            gwc_channels=self.features.gwc_channels,
            concat_channels=self.features.concat_channels,
            groups=groups,
            channels=scaled(guide_channels, width),
            guide_hourglasses=guide_hourglasses,
        )
        self.aggregation = FastGFMAggregation(
            self.cost_volume.out_channels, scaled(channels, width), num_hourglasses
        )
        self.regression = TopKRegression(k=topk)
        self.convex: ConvexUpsampling | None = None
        if upsampling == "convex":
            self.convex = ConvexUpsampling(
                self.features.quarter_channels, self.features.half_channels, width=width
            )
        self.head_names: list[str] = list(self.aggregation.head_names)
        self.final_name = self.head_names[-1]
        self.guide_name = "guide"
        init_weights(self)

    def regress(
        self,
        cost: torch.Tensor,
        size: tuple[int, int],
        weights: torch.Tensor | None = None,
        with_confidence: bool = False,
    ) -> torch.Tensor:
        """``cost [B, 1, D', h, w]`` (``D' >= max_disp / 4``) -> disparity ``[B, 1, *size]``.

        Top-k over the first ``max_disp / 4`` candidates at 1/4 resolution, x 4 (quarter
        pixels to pixels), then upsampled to ``size`` (the padded input size ``4h x 4w``):
        bilinearly, or with the convex ``weights [B, 9, 4h, 4w]`` when given.
        ``with_confidence``: ``[B, 2, *size]``, the disparity and its confidence (module
        docstring), upsampled alike.
        """
        cost_q = cost[:, 0, : self.num_disparities]  # [B, D, h, w]
        prob, candidates = self.regression.distribution(cost_q)  # [B, k, h, w] each
        disp_q = expectation(prob, candidates)  # [B, 1, h, w], quarter pixels
        maps = disp_q
        if with_confidence:
            conf = window_mass(prob, candidates, disp_q, CONFIDENCE_RADIUS)
            maps = torch.cat((disp_q, conf), 1)  # [B, 2, h, w]
        if weights is not None:
            up = convex_upsample(maps, weights)
        else:
            up = F.interpolate(maps, size, mode="bilinear", align_corners=False)
        return torch.cat((up[:, :1] * FACTOR, up[:, 1:]), 1)  # disparity in pixels

    def forward(self, left: torch.Tensor, right: torch.Tensor) -> dict:
        """``left, right [B, 3, H, W]`` (normalised RGB, any H, W) -> ``disp``, ``disp_preds``."""
        w = left.shape[-1]
        left, right, top, (hp, wp) = pad_pair(left, right, self.stride)
        num_d = math.ceil(self.num_disparities / 4) * 4  # the hourglasses halve D twice

        feat_l, feat_r = self.features(left), self.features(right)
        volume, extras = self.cost_volume(feat_l, feat_r, num_d)
        (cost,) = self.aggregation(volume)
        weights = None
        if self.convex is not None:
            weights = self.convex.weights(feat_l["quarter"], feat_l["half"])  # [B, 9, hp, wp]
        final = self.regress(cost, (hp, wp), weights, with_confidence=not self.training)
        preds = {self.final_name: final[:, :1]}
        if self.training:
            preds[self.guide_name] = self.regress(extras["guide"], (hp, wp), weights)
        preds = {k: v[..., top:, :w] for k, v in preds.items()}
        out = {"disp": preds[self.final_name], "disp_preds": preds}
        if not self.training:
            out["disp_confidence"] = final[:, 1:, top:, :w]
        return out
