"""FAMNet, and real-time semantic stereo: FAMNet with SGNet's modules.

FAMNet (Symmetry 2025, section 3, Fig. 2) is a straight pipeline; with SGNet's modules on (SGNet
sections 3.2-3.4) it becomes a real-time semantic stereo network, which none of the papers
ships::

    left, right [B, 3, H, W]  (padded at the top and the right to a multiple of 32)
      -> MobileNetV2 U-Net, both views in one batch              1/2 (left), 1/4, 1/8, 1/16
      -> FACV (famnet_facv.py)                                   V [B, C_f, D, H/4, W/4]
         (confidence module: V <- V * confidence, or the aggregated cost, see below)
      -> MAA (maa.py)                                            cost [B, 1, D, H/4, W/4]
      -> top-k (k = 2) over the D = max_disp/4 candidates       disp_q [B, 1, H/4, W/4]
      -> convex "superpixel" x4 upsampling (upsampling.py)      disp2 [B, 1, H, W]
      -> (model.famnet.refinement: StereoNet's image-guided
          full-resolution refinement, refinement.py)             disp2 refined in place
      -> category-wise residual (SGNet 3.3)                     disp3 [B, 1, H, W]
    left 1/4 map -> semantic branch (SGNet 3.2) -> bilinear x4   sem_logits [B, K, H, W]

Outputs (the contract of every model in the project): ``disp`` (the final disparity,
pixels, left view), ``disp_preds`` with

* ``disp1``: the top-k disparity at 1/4 upsampled bilinearly (times 4), training only: CoEx
  supervises it with weight 0.3 beside the final 1.0 (FAMNet's loss is a smooth L1 on the
  final output only: weights ``[0, 1]``);
* ``disp2``: the convex-upsampled disparity (FAMNet's output), refined from the left image
  when ``refinement`` is on (not in FAMNet: the thin structures that matching at 1/4 loses);
* ``disp3``: ``disp2`` refined by the residual module, when it is on (then the final one);

``sem_logits`` with the semantic branch, ``confidence`` ``[B, 1, D, ceil(H/4), ceil(W/4)]``
with the confidence module, and in eval mode ``disp_confidence`` ``[B, 1, H, W]`` in [0, 1]
(see "Per-pixel confidence" below). ``head_names = ["disp1", "disp2"]``, ``final_name`` is ``disp2``
or ``disp3``; so the loss composer's ``loss.disp_weights`` has two weights, and with the
residual module the second goes to ``disp3`` (``disp2`` is then unsupervised, as SGNet leaves
disp3 of PSMNet).

SGNet's modules here (the choices a reader should check):

* semantic branch (SGNet 3.2: two residual blocks, pyramid pooling, classifier) on the left
  view's U-Net 1/4 map (48 ch); its width ``semantic_channels`` defaults to 48 (the map's
  own width), not SGNet's 256, which at 1/4 resolution would cost several times FAMNet
  itself (with 48, FAMNet + all SGNet modules runs in about 1.25x FAMNet's CPU time);
* confidence module (SGNet 3.4) correlates FACV's matching features and the semantic features
  of both views; ``confidence_target="volume"`` (default) multiplies FACV's volume, the volume
  MAA aggregates, so every later stage reads the weighted volume; ``"cost"`` multiplies MAA's
  output cost instead (what SGNet does to PSMNet's first head);
* residual module (SGNet 3.3) on the final full-resolution disparity;
* SGNet's boundary and smooth losses need nothing of the model beyond ``sem_logits`` and
  ``disp``.

Per-pixel confidence (``disp_confidence``, eval mode; models/uncertainty.py): the probability
mass of the final regression's distribution, the softmax over the top-k of the ``D`` quarter
candidates, within +-1 px of the disparity it gives. The candidates are 4 px apart, so +-1 px
is a radius of 1/4 of a candidate (:data:`CONFIDENCE_RADIUS`): a candidate within 1/4 of the
quarter-resolution disparity counts fully, its weight falls linearly to 0 at 1 1/4 candidates
(the uncertainty module's unit cells, 4 px wide here). A peaked top-2 gives 1; an even split
between two neighbouring candidates 3/4 (the disparity lies 2 px from each); an even split
between two candidates 3 or more apart (a bimodal pixel) 0, since the disparity falls between
the modes. The quarter-resolution map is upsampled with the convex weights of the disparity
(a convex combination stays in [0, 1]). With the residual module the confidence is still that
of ``disp2``'s distribution: the residual is not a distribution.
"""

from __future__ import annotations

import math
from pathlib import Path

import torch
import torch.nn.functional as F
from torch import nn

from semstereo.errors import ConfigError
from semstereo.models.blocks import init_weights, pad_pair, scaled
from semstereo.models.confidence import ConfidenceModule
from semstereo.models.famnet_facv import FAMNetFACV
from semstereo.models.maa import MAA
from semstereo.models.mobilenet_unet import MobileNetUNet
from semstereo.models.refinement import STEREONET_DILATIONS, ImageGuidedRefinement
from semstereo.models.regression import TopKRegression, expectation, window_mass
from semstereo.models.residual import CategoryResidual
from semstereo.models.semantic import SemanticBranch
from semstereo.models.upsampling import FACTOR, ConvexUpsampling, convex_upsample
from semstereo.registry import NETWORKS

STRIDE = 32  # MobileNetV2's 1/32 level
CONFIDENCE_TARGETS = ("volume", "cost")
# +-1 px at full resolution, in the units of the 1/4-resolution candidates (4 px apart)
CONFIDENCE_RADIUS = 1.0 / FACTOR


@NETWORKS.register("famnet")
class FAMNet(nn.Module):
    """FAMNet (FAMNet section 3) with optional SGNet modules; see the module docstring.

    Keyword args (all explicit; channel counts are at width 1 and scale with ``width``):
        max_disp: disparity range in pixels, a multiple of 4 (192 in the paper).
        width: channel multiplier (1.0 = the paper's network; tests use tiny widths).
        topk: k of the top-k regression at 1/4 resolution (FAMNet: 2).
        groups, group_channels, concat_channels, volume_channels, pyramid_channels,
        facv_reduction: FACV's sizes (famnet_facv.py: G = 8, 6 per group, C_c = 8,
            C_f = 8, P = 16, reduction 4).
        maa_channels: MAA's 1/8 and 1/16 channels ((16, 32)).
        reduction: R of MAA's dual attention (4).
        spatial_kernel: k of MAA's 1 x k x k spatial attention (7).
        num_classes: K of the semantic branch; 0 = no semantic branch (FAMNet itself).
        semantic_channels, semantic_pool_sizes: the branch's width and pyramid bins.
        confidence, confidence_mode, confidence_channels: SGNet's confidence module.
        confidence_target: ``volume`` (FACV's volume, before MAA) or ``cost`` (MAA's output).
        residual: SGNet's category-wise residual module.
        pretrained: torchvision's ImageNet ``mobilenet_v2`` state dict (a local file) for the
            encoder; empty = random initialisation.

    Attributes: ``head_names``, ``final_name``, ``guide_name`` (None), ``stride`` (32),
    ``max_disp``, ``num_classes``.
    """

    def __init__(
        self,
        *,
        max_disp: int = 192,
        width: float = 1.0,
        topk: int = 2,
        groups: int = 8,
        group_channels: int = 6,
        concat_channels: int = 8,
        volume_channels: int = 8,
        pyramid_channels: int = 16,
        facv_reduction: int = 4,
        maa_channels: tuple[int, int] | list[int] = (16, 32),
        reduction: int = 4,
        spatial_kernel: int = 7,
        num_classes: int = 0,
        semantic_channels: int = 48,
        semantic_pool_sizes: tuple[int, ...] | list[int] = (1, 2, 3, 6),
        confidence: bool = False,
        confidence_mode: str = "mul",
        confidence_channels: int = 8,
        confidence_target: str = "volume",
        residual: bool = False,
        refinement: bool = False,
        refinement_channels: int = 32,
        refinement_dilations: tuple[int, ...] | list[int] = STEREONET_DILATIONS,
        refinement_warp_error: bool = True,
        pretrained: str | Path = "",
    ) -> None:
        super().__init__()
        if max_disp <= 0 or max_disp % 4:
            raise ConfigError(f"model.max_disp must be a positive multiple of 4, got {max_disp}")
        if width <= 0:
            raise ConfigError(f"model.width must be positive, got {width}")
        if (confidence or residual) and num_classes < 1:
            raise ConfigError(
                "the confidence and residual modules need the semantic branch "
                "(model.semantic.enabled=true)"
            )
        if confidence_target not in CONFIDENCE_TARGETS:
            raise ConfigError(
                f"model.confidence.target must be one of {', '.join(CONFIDENCE_TARGETS)}, got "
                f"{confidence_target!r}"
            )
        self.max_disp = int(max_disp)
        self.num_disparities = self.max_disp // 4
        self.stride = STRIDE
        self.num_classes = int(num_classes)
        self.confidence_target = confidence_target

        self.features = MobileNetUNet(width=width)
        f = self.features
        self.cost_volume = FAMNetFACV(
            quarter_channels=f.quarter_channels,
            half_channels=f.half_channels,
            eighth_channels=f.eighth_channels,
            groups=groups,
            group_channels=group_channels,
            concat_channels=concat_channels,
            channels=volume_channels,
            pyramid_channels=pyramid_channels,
            reduction=facv_reduction,
            width=width,
        )
        self.aggregation = MAA(
            self.cost_volume.out_channels,
            [scaled(c, width) for c in maa_channels],
            reduction=reduction,
            spatial_kernel=spatial_kernel,
        )
        self.regression = TopKRegression(k=topk)
        self.upsampling = ConvexUpsampling(f.quarter_channels, f.half_channels, width=width)

        self.semantic: SemanticBranch | None = None
        self.confidence: ConfidenceModule | None = None
        self.residual: CategoryResidual | None = None
        if self.num_classes:
            self.semantic = SemanticBranch(
                f.quarter_channels,
                scaled(semantic_channels, width),
                semantic_pool_sizes,
                self.num_classes,
            )
        if confidence:
            self.confidence = ConfidenceModule(confidence_mode, scaled(confidence_channels, width))

        self.refinement: ImageGuidedRefinement | None = None
        if refinement:
            self.refinement = ImageGuidedRefinement(
                max_disp=self.max_disp,
                channels=scaled(refinement_channels, width),
                dilations=refinement_dilations,
                warp_error=refinement_warp_error,
            )

        self.head_names: list[str] = ["disp1", "disp2"]
        self.final_name = "disp2"
        if residual:
            self.residual = CategoryResidual(self.num_classes, self.max_disp)
            self.final_name = "disp3"
        self.guide_name: str | None = None
        init_weights(self)
        if self.residual is not None:
            self.residual.reset_last_layer()
        if self.refinement is not None:
            self.refinement.reset_last_layer()
        if pretrained:
            self.features.load_pretrained(pretrained)

    # ------------------------------------------------------------------------------------
    def regress(
        self, cost: torch.Tensor, quarter: torch.Tensor, half: torch.Tensor
    ) -> tuple[dict[str, torch.Tensor], torch.Tensor | None]:
        """``cost [B, 1, D', h, w]`` (D' >= D candidates; the first D are used) and the left
        view's 1/4 and 1/2 maps -> ``(preds, confidence)``.

        ``preds``: ``{"disp2": convex x4 [B, 1, 4h, 4w]}`` plus, in training, ``"disp1"``: the
        same top-k disparity upsampled bilinearly; full-resolution pixels. ``confidence``
        (eval mode only, else None): ``[B, 1, 4h, 4w]`` in [0, 1], the top-k distribution's
        mass within +-1 px of the disparity (:data:`CONFIDENCE_RADIUS`), upsampled with the
        same convex weights as the disparity.
        """
        cost_q = cost[:, 0, : self.num_disparities]  # [B, D, h, w]
        prob, candidates = self.regression.distribution(cost_q)  # [B, k, h, w] each
        disp_q = expectation(prob, candidates)  # [B, 1, h, w], 1/4 px
        weights = self.upsampling.weights(quarter, half)  # [B, 9, 4h, 4w]
        if self.training:
            size = (FACTOR * disp_q.shape[-2], FACTOR * disp_q.shape[-1])
            disp1 = F.interpolate(disp_q * FACTOR, size, mode="bilinear", align_corners=False)
            return {"disp1": disp1, "disp2": convex_upsample(disp_q, weights) * FACTOR}, None
        conf_q = window_mass(prob, candidates, disp_q, CONFIDENCE_RADIUS)  # [B, 1, h, w]
        both = convex_upsample(torch.cat((disp_q, conf_q), 1), weights)  # [B, 2, 4h, 4w]
        return {"disp2": both[:, :1] * FACTOR}, both[:, 1:]

    def forward(self, left: torch.Tensor, right: torch.Tensor) -> dict:
        """``left, right [B, 3, H, W]`` (normalised RGB, any H, W) -> the output dict (see the
        module docstring)."""
        w = left.shape[-1]
        left, right, top, (hp, wp) = pad_pair(left, right, self.stride)
        # MAA halves D twice
        num_d = math.ceil(self.num_disparities / 4) * 4

        maps_l, maps_r = self.features.forward_pair(left, right)
        volume, extras = self.cost_volume(maps_l, maps_r, num_d)  # [B, C_f, D', h, w]

        out: dict = {}
        sem_full = None
        conf = None
        if self.semantic is not None:
            logits, sem_l = self.semantic(maps_l["quarter"])
            sem_full = F.interpolate(logits, (hp, wp), mode="bilinear", align_corners=False)
            out["sem_logits"] = sem_full[..., top:, :w]
            if self.confidence is not None:
                # the right view's semantic features only: no loss reads right-view logits
                _, sem_r = self.semantic(maps_r["quarter"], with_logits=False)
                conf = self.confidence(
                    extras["match_left"], extras["match_right"], sem_l, sem_r, num_d
                )  # [B, 1, D', h, w]
                out["confidence"] = conf[:, :, : self.num_disparities, top // 4 :, : (w + 3) // 4]
        if conf is not None and self.confidence_target == "volume":
            volume = volume * conf
        cost = self.aggregation(volume)  # [B, 1, D', h, w]
        if conf is not None and self.confidence_target == "cost":
            cost = cost * conf

        preds, disp_confidence = self.regress(cost, maps_l["quarter"], maps_l["half"])
        if self.refinement is not None:
            preds["disp2"] = self.refinement(preds["disp2"], left, right)
        if self.residual is not None:
            preds[self.final_name] = self.residual(preds["disp2"], sem_full)
        preds = {k: v[..., top:, :w] for k, v in preds.items()}
        out["disp"] = preds[self.final_name]
        out["disp_preds"] = preds
        if disp_confidence is not None:
            out["disp_confidence"] = disp_confidence[..., top:, :w]
        return out
