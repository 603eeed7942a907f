"""The assembled network (SGNet section 3.1, Fig. 1) and ``build_model(cfg)``.

::

    left, right [B, 3, H, W]   (padded at the top and the right to a multiple of ``stride``)
      -> SharedEncoder (firstconv, layer1, layer2)              half 1/2, quarter 1/4
         (DFM feature modulation of each view's quarter map, disparity path only)
      -> disparity features (BACKBONES: psmnet | gwcnet)        gwc / concat / match, 1/4
      -> cost volume (COST_VOLUMES)                             [B, C, D, H/4, W/4]
         (confidence, target volume: the volume x confidence)
      -> aggregation (AGGREGATIONS)                             one cost per head
         (confidence, target disp1: disp1's cost; target cost: every head's cost)
      -> DisparityHead: regression at full resolution (trilinear upsampling of the cost to
         [max_disp, H, W]) or at 1/4 (x4, bilinear / convex upsampling)
                                                                disp heads [B, 1, H, W]
      -> residual module on the last head                      disp4 (SGNet) [B, 1, H, W]
    quarter -> semantic branch (left; also right when the confidence module needs it)
            -> bilinear to [B, K, H, W]                          sem_logits

The confidence module's targets and how it weights (``confidence_target``,
``confidence_apply``) are described in :mod:`semstereo.models.confidence`; where the regression
reads the cost and the per-pixel confidence ``disp_confidence`` in
:mod:`semstereo.models.disparity_head`.

**DFM** (DFMNet section 3.1.1, :mod:`semstereo.models.dfm`): DFMNet modulates "the local
features obtained through the shallow feature extraction layer", ``C x H/4 x W/4``, and
builds its cost volume from the three levels 64 / 128 / 128 above them. Here that is the
shared encoder's 1/4 map (layer2, 64 channels at width 1), modulated for each view before
layer3 / layer4, so the group-wise features ``cat(layer2, layer3, layer4)`` and everything
after them read the modulated map. The semantic branch (SGNet's, not in DFMNet) reads the
unmodulated map: the modulation is part of the disparity path and the semantic features
the confidence module correlates stay the branch's own.

Only the assembly reads the config (:func:`build_model`); every part takes explicit keyword
arguments. Modules that a configuration does not use are not built, so one backward pass
reaches every parameter (DDP needs no ``find_unused_parameters``).

Inside, the disparity axis of the volume is padded to a multiple of 4 (the hourglasses halve
it twice) and cropped back to ``D = max_disp / 4`` before the regression; with the papers'
``max_disp = 192`` nothing changes.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn

from semstereo.config import Config
from semstereo.data.batch import ModelOutput
from semstereo.data.labels import get_label_set
from semstereo.errors import ConfigError
from semstereo.models import aggregation as _aggregation  # noqa: F401  (registers)
from semstereo.models import cfv as _cfv  # noqa: F401
from semstereo.models import cost_volumes as _cost_volumes  # noqa: F401
from semstereo.models import encoder as _encoder  # noqa: F401
from semstereo.models import facv as _facv  # noqa: F401
from semstereo.models import regression as _regression  # noqa: F401
from semstereo.models.blocks import init_weights, pad_pair, scaled
from semstereo.models.confidence import (
    ConfidenceModule,
    check_confidence_options,
    confidence_weighting,
)
from semstereo.models.dfm import build_feature_modulation
from semstereo.models.disparity_head import DisparityHead, upsample_cost
from semstereo.models.encoder import SharedEncoder
from semstereo.models.realtime_builder import build_realtime
from semstereo.models.residual import CategoryResidual
from semstereo.models.semantic import SemanticBranch
from semstereo.registry import AGGREGATIONS, BACKBONES, COST_VOLUMES, REGRESSIONS

__all__ = ["STRIDE", "StereoNet", "build_model", "upsample_cost"]

STRIDE = 16  # 1/4 resolution x two stride-2 hourglass levels


def _lookup(registry, name: str, key: str):
    try:
        return registry.get(name)
    except KeyError as e:
        raise ConfigError(f"{key}: {e.args[0]}") from None


class StereoNet(nn.Module):
    """PSMNet / GwcNet disparity branch with optional SGNet semantic modules.

    Keyword args (all explicit; :func:`build_model` fills them from the config):
        backbone: ``psmnet`` | ``gwcnet`` (disparity features and default aggregation).
        max_disp: disparity range in pixels, a multiple of 4 (192 in the papers).
        width: channel multiplier (1.0 = the papers' widths). Every channel count is
            ``round(c * width)``; a width that leaves the group-wise features (320 x width)
            not divisible by ``groups`` is a ConfigError (with 40 groups: use a multiple of
            0.125), never silently adapted.
        spp_pool_sizes: PSMNet's pyramid pooling kernels at 1/4 resolution.
        cost_volume: ``concat`` | ``gwc`` | ``gwc_concat`` | ``correlation`` | ``facv`` | ``cfv``.
        groups: group-wise correlation groups (40).
        concat_channels: GwcNet's compressed concatenation features (12; CFV: 32). PSMNet's
            concatenation features are its own 32-channel output.
        facv, cfv: extra keyword arguments of those volumes (channel counts before ``width``).
        aggregation: ``auto`` (the backbone's) | ``psmnet`` | ``gwcnet``.
        num_hourglasses: hourglasses of the aggregation (3; GwcNet allows 0).
        align_corners: of the trilinear head upsampling and PSMNet's pooling upsampling.
        regression: ``soft_argmin`` | ``topk``; ``topk``: its k.
        regression_resolution: ``full`` | ``quarter``; ``upsampling``: ``bilinear`` |
            ``convex`` (quarter only); see :mod:`semstereo.models.disparity_head`.
        feature_modulation: ``none`` | ``dfm`` on each view's 1/4 encoder map (disparity path;
            module docstring); ``modulation_args`` its keywords (``reduction``, ``combine``).
        num_classes: K of the semantic branch, 0 = no semantic branch.
        semantic_channels, semantic_pool_sizes: the branch's width and pyramid bins.
        confidence, confidence_mode, confidence_channels: SGNet's confidence module.
        confidence_target: ``auto`` | ``disp1`` | ``cost`` | ``volume``; confidence_apply:
            ``score`` | ``log`` (:mod:`semstereo.models.confidence`).
        residual: SGNet's residual module.

    Attributes: ``head_names``, ``final_name``, ``guide_name`` (``"guide"`` with CFV, else
    None), ``stride``, ``max_disp``, ``num_classes``, ``confidence_target`` (resolved: never
    ``auto``; None without the module).
    """

    def __init__(
        self,
        *,
        backbone: str = "psmnet",
        max_disp: int = 192,
        width: float = 1.0,
        spp_pool_sizes: list[int] | tuple[int, ...] = (64, 32, 16, 8),
        cost_volume: str = "concat",
        groups: int = 40,
        concat_channels: int = 12,
        facv: dict | None = None,
        cfv: dict | None = None,
        aggregation: str = "auto",
        num_hourglasses: int = 3,
        align_corners: bool = False,
        regression: str = "soft_argmin",
        topk: int = 2,
        regression_resolution: str = "full",
        upsampling: str = "bilinear",
        feature_modulation: str = "none",
        modulation_args: dict | None = None,
        num_classes: int = 0,
        semantic_channels: int = 256,
        semantic_pool_sizes: list[int] | tuple[int, ...] = (1, 2, 3, 6),
        confidence: bool = False,
        confidence_mode: str = "mul",
        confidence_channels: int = 8,
        confidence_target: str = "auto",
        confidence_apply: str = "score",
        residual: bool = False,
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
        check_confidence_options(confidence_target, confidence_apply)
        self.max_disp = int(max_disp)
        self.num_disparities = self.max_disp // 4
        self.stride = STRIDE
        self.num_classes = int(num_classes)
        self.align_corners = bool(align_corners)

        volume_cls = _lookup(COST_VOLUMES, cost_volume, "model.cost_volume.type")
        needs = set(volume_cls.needs)
        self.encoder = SharedEncoder(width)
        self.feature_modulation = build_feature_modulation(
            feature_modulation, self.encoder.quarter_channels, **(modulation_args or {})
        )
        if cost_volume == "cfv":
            concat_channels = (cfv or {}).get("concat_channels", 32)
        wants_concat = "concat" in needs
        self.features = _lookup(BACKBONES, backbone, "model.backbone")(
            width=width,
            spp_pool_sizes=spp_pool_sizes,
            build_concat=wants_concat or "match" in needs or confidence,
            align_corners=align_corners,
            concat_channels=scaled(concat_channels, width) if wants_concat else 0,
        )
        extra = {"facv": facv or {}, "cfv": cfv or {}}.get(cost_volume, {})
        extra = {
            k: scaled(v, width) if k.endswith("channels") else v
            for k, v in extra.items()
            if k != "concat_channels"  # CFV's N went to the backbone above
        }
        self.cost_volume = volume_cls(
            gwc_channels=self.features.gwc_channels,
            concat_channels=self.features.concat_channels,
            half_channels=self.encoder.half_channels,
            groups=groups,
            **extra,
        )
        agg_name = backbone if aggregation == "auto" else aggregation
        self.aggregation = _lookup(AGGREGATIONS, agg_name, "model.aggregation.type")(
            in_channels=self.cost_volume.out_channels,
            channels=scaled(32, width),
            num_hourglasses=num_hourglasses,
            align_corners=align_corners,
        )
        self.head = DisparityHead(
            regression=_lookup(REGRESSIONS, regression, "model.regression.type")(k=topk),
            max_disp=self.max_disp,
            resolution=regression_resolution,
            upsampling=upsampling,
            align_corners=align_corners,
            quarter_channels=self.encoder.quarter_channels,
            half_channels=self.encoder.half_channels,
            width=width,
        )

        self.semantic: SemanticBranch | None = None
        self.confidence: ConfidenceModule | None = None
        self.residual: CategoryResidual | None = None
        self.confidence_target: str | None = None
        self.confidence_apply = confidence_apply
        if self.num_classes:
            self.semantic = SemanticBranch(
                self.encoder.quarter_channels,
                scaled(semantic_channels, width),
                semantic_pool_sizes,
                self.num_classes,
            )
        if confidence:
            self.confidence = ConfidenceModule(confidence_mode, scaled(confidence_channels, width))
            self.confidence_target = self._resolve_target(confidence_target, agg_name)

        self.head_names: list[str] = list(self.aggregation.head_names)
        self.final_name = self.head_names[-1]
        if residual:
            self.residual = CategoryResidual(self.num_classes, self.max_disp)
            self.final_name = f"disp{int(self.head_names[-1][4:]) + 1}"
        self.guide_name: str | None = "guide" if cost_volume == "cfv" else None
        init_weights(self)
        if self.residual is not None:
            self.residual.reset_last_layer()

    # ------------------------------------------------------------------------------------
    def _resolve_target(self, target: str, aggregation: str) -> str:
        """``auto`` resolved for this aggregation; ``disp1`` where it would not reach the final
        disparity is a ConfigError (see :mod:`semstereo.models.confidence`)."""
        accumulates = self.aggregation.heads_accumulate
        if target == "auto":
            target = "disp1" if accumulates else "volume"
        elif target == "disp1" and not accumulates:
            raise ConfigError(
                f"model.confidence.target=disp1: the {aggregation} aggregation's later heads do "
                "not read disp1's cost, so the confidence would not change the final "
                "disparity; use model.confidence.target=volume or cost (or auto)"
            )
        check_confidence_options(target, self.confidence_apply)
        return target

    def _check_size(self, h: int, w: int) -> None:
        need = self.features.min_input_size()
        if need and (h < need or w < need):
            sizes = list(self.features.pool_sizes)
            raise ConfigError(
                f"input {h}x{w} (after padding to a multiple of {self.stride}) is too small for "
                f"model.spp_pool_sizes={sizes}: the largest pooling kernel needs inputs of at "
                f"least {need}x{need}. Use larger inputs or smaller kernels, e.g. "
                f"model.spp_pool_sizes=[{','.join(str(max(1, s // 2)) for s in sizes)}]"
            )

    def forward(self, left: torch.Tensor, right: torch.Tensor) -> ModelOutput:
        """``left, right [B, 3, H, W]`` (normalised RGB) -> the output dict (``ModelOutput``).

        ``disp`` [B, 1, H, W] (pixels, left view); ``disp_preds`` {name: [B, 1, H, W]} (every
        head in training, the final one (and the head it refines) in eval; CFV's ``guide`` in
        training); ``sem_logits`` [B, K, H, W] (left view) with the semantic branch;
        ``confidence`` [B, 1, D, ceil(H/4), ceil(W/4)] with the confidence module;
        ``disp_confidence`` [B, 1, H, W] in [0, 1] in eval mode: the probability mass of the
        last aggregation head's regression distribution within 1 pixel of that head's
        disparity (with the residual module: the distribution the refined head was regressed
        from, around its unrefined disparity; see :mod:`semstereo.models.disparity_head`).
        The contract is :class:`semstereo.data.batch.ModelOutput`.
        """
        w = left.shape[-1]
        left, right, top, (hp, wp) = pad_pair(left, right, self.stride)
        self._check_size(hp, wp)
        num_d = math.ceil(self.num_disparities / 4) * 4

        enc_l, enc_r = self.encoder(left), self.encoder(right)
        quarter_l, quarter_r = enc_l["quarter"], enc_r["quarter"]
        if self.feature_modulation is not None:
            quarter_l = self.feature_modulation(quarter_l)
            quarter_r = self.feature_modulation(quarter_r)
        feat_l = {**self.features(quarter_l), **enc_l, "quarter": quarter_l}
        feat_r = {**self.features(quarter_r), **enc_r, "quarter": quarter_r}
        volume, extras = self.cost_volume(feat_l, feat_r, num_d)

        out: dict = {}
        sem_full = None
        weighting = None
        if self.semantic is not None:
            logits, sem_feat_l = self.semantic(enc_l["quarter"])
            sem_full = F.interpolate(logits, (hp, wp), mode="bilinear", align_corners=False)
            out["sem_logits"] = sem_full[..., top:, :w]
            if self.confidence is not None:
                # the right view's semantic features only: no loss reads right-view logits
                _, sem_feat_r = self.semantic(enc_r["quarter"], with_logits=False)
                conf_logits = self.confidence(
                    feat_l["match"], feat_r["match"], sem_feat_l, sem_feat_r, num_d, logits=True
                )  # [B, 1, D', h, w]
                conf = torch.sigmoid(conf_logits)
                out["confidence"] = conf[:, :, : self.num_disparities, top // 4 :, : (w + 3) // 4]
                weighting = confidence_weighting(conf_logits, self.confidence_apply)
                if self.confidence_target == "volume":
                    volume = volume * conf  # [B, C, D', h, w] x [B, 1, D', h, w]

        final_only = not self.training
        costs = self.aggregation(
            volume,
            confidence=weighting if self.confidence_target == "disp1" else None,
            final_only=final_only,
        )
        if self.confidence_target == "cost":
            costs = [c if c is None else weighting(c) for c in costs]

        weights = self.head.guidance(feat_l["quarter"], enc_l["half"])
        preds: dict[str, torch.Tensor] = {}
        last = len(costs) - 1
        disp_conf = None
        for i, (name, cost) in enumerate(zip(self.head_names, costs)):
            if cost is None or (final_only and i != last):
                continue
            preds[name], c = self.head(
                cost, (hp, wp), weights=weights, with_confidence=final_only and i == last
            )
            disp_conf = c if c is not None else disp_conf
        if self.residual is not None:
            preds[self.final_name] = self.residual(preds[self.head_names[-1]], sem_full)
        if self.guide_name is not None and not final_only:
            preds[self.guide_name], _ = self.head(extras["guide"], (hp, wp), weights=weights)
        preds = {k: v[..., top:, :w] for k, v in preds.items()}
        out["disp"] = preds[self.final_name]
        out["disp_preds"] = preds
        if disp_conf is not None:
            out["disp_confidence"] = disp_conf[..., top:, :w]
        return out


def build_model(cfg: Config) -> StereoNet:
    """The network described by ``cfg.model`` (K from ``cfg.data.label_set`` when
    ``model.semantic.num_classes`` is 0)."""
    if cfg.model.network != "stereo_net":  # FAMNet, Fast-GFM: models/realtime_builder.py
        return build_realtime(cfg)
    m = cfg.model
    num_classes = 0
    if m.semantic.enabled:
        num_classes = m.semantic.num_classes or get_label_set(cfg.data.label_set).num_classes
    cv = m.cost_volume
    return StereoNet(
        backbone=m.backbone,
        max_disp=m.max_disp,
        width=m.width,
        spp_pool_sizes=list(m.spp_pool_sizes),
        cost_volume=cv.type,
        groups=cv.groups,
        concat_channels=cv.concat_channels,
        facv={
            "channels": cv.facv.channels,
            "pyramid_channels": cv.facv.pyramid_channels,
            "reduction": cv.facv.reduction,
        },
        cfv={
            "concat_channels": cv.cfv.concat_channels,
            "channels": cv.cfv.channels,
            "guide_hourglasses": cv.cfv.guide_hourglasses,
        },
        aggregation=m.aggregation.type,
        num_hourglasses=m.aggregation.num_hourglasses,
        align_corners=m.aggregation.align_corners,
        regression=m.regression.type,
        topk=m.regression.k,
        regression_resolution=m.regression.resolution,
        upsampling=m.regression.upsampling,
        feature_modulation=m.feature_modulation.type,
        modulation_args={
            "reduction": m.feature_modulation.reduction,
            "combine": m.feature_modulation.combine,
        },
        num_classes=num_classes,
        semantic_channels=m.semantic.channels,
        semantic_pool_sizes=list(m.semantic.pool_sizes),
        confidence=m.confidence.enabled,
        confidence_mode=m.confidence.mode,
        confidence_channels=m.confidence.channels,
        confidence_target=m.confidence.target,
        confidence_apply=m.confidence.apply,
        residual=m.residual.enabled,
    )
