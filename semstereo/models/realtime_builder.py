"""``build_realtime(cfg)``: the real-time networks (``model.network: famnet | fastgfm``).

:func:`semstereo.models.stereo_net.build_model` hands every config whose ``model.network`` is
not ``stereo_net`` to :func:`build_realtime`; like it, this is model code that reads the
config, and nothing below it does.

Which keys each network reads:

* ``famnet`` (:class:`~semstereo.models.realtime.FAMNet`): ``model.max_disp``, ``width``,
  ``encoder.pretrained``, every key of ``model.famnet``, and SGNet's switches
  ``model.semantic.enabled`` / ``num_classes`` / ``pool_sizes``, ``model.confidence.enabled``
  / ``mode`` / ``channels`` / ``target`` and ``model.residual.enabled``. ``model.confidence.target``
  means what it means on StereoNet: ``volume`` (and ``auto``) weights the cost volume the
  aggregation reads (FACV's, before MAA), ``cost`` the aggregated cost (MAA's output); ``disp1``
  (PSMNet's first head) has no counterpart and is an error, as is ``apply: log`` (FAMNet
  multiplies the scores, SGNet's literal form). The semantic branch's width is
  ``model.famnet.semantic_channels`` (48, the width of the 1/4 map it reads), not
  ``model.semantic.channels`` (StereoNet's 256).
* ``fastgfm`` (:class:`~semstereo.models.fastgfm.FastGFM`): ``model.max_disp``, ``width``,
  every key of ``model.fastgfm`` and ``model.feature_modulation`` (DFM on the fused 1/4
  features; not in the paper, off by default). It has no semantic branch and no pretrained
  encoder (its GFM blocks are MobileNetV2's with SE and dilations: no ImageNet file fits them).

The StereoNet keys (``model.backbone``, ``spp_pool_sizes``, ``cost_volume``, ``aggregation``,
``regression``, ``semantic.channels``) mean nothing to these networks. A config that sets one of
them away from its default is built all the same (tools that shrink every shipped config for a
test or a benchmark set them on every config) but logs a warning naming the keys and the
network's own section, so that a setting is never ignored silently.
"""

from __future__ import annotations

import logging
from typing import Any

from torch import nn

from semstereo.config import Config, ModelConfig, to_dict
from semstereo.data.labels import get_label_set
from semstereo.errors import ConfigError
from semstereo.models.fastgfm import FastGFM
from semstereo.models.realtime import FAMNet

# the ModelConfig keys only StereoNet reads (dotted, below ``model.``)
STEREO_NET_KEYS = ("backbone", "spp_pool_sizes", "cost_volume", "aggregation", "regression",
                   "semantic.channels")  # fmt: skip
OWN_SECTION = {"famnet": "model.famnet", "fastgfm": "model.fastgfm"}

log = logging.getLogger(__name__)


def _flatten(tree: Any, prefix: str) -> dict[str, Any]:
    if isinstance(tree, dict):
        out: dict[str, Any] = {}
        for key, value in tree.items():
            out.update(_flatten(value, f"{prefix}.{key}"))
        return out
    return {prefix: tree}


def _pick(tree: dict[str, Any], dotted: str) -> Any:
    for part in dotted.split("."):
        tree = tree[part]
    return tree


def stereo_net_keys_set(model_cfg: ModelConfig) -> list[str]:
    """The StereoNet-only keys of ``model_cfg`` that differ from their defaults (dotted,
    ``model.``-prefixed, sorted)."""
    ours, defaults = to_dict(model_cfg), to_dict(ModelConfig())
    changed = []
    for key in STEREO_NET_KEYS:
        mine = _flatten(_pick(ours, key), f"model.{key}")
        default = _flatten(_pick(defaults, key), f"model.{key}")
        changed += [k for k, v in mine.items() if v != default.get(k)]
    return sorted(changed)


def _num_classes(cfg: Config) -> int:
    s = cfg.model.semantic
    if not s.enabled:
        return 0
    return s.num_classes or get_label_set(cfg.data.label_set).num_classes


def _famnet_confidence_target(m: ModelConfig) -> str:
    """``model.confidence.target`` / ``apply`` as FAMNet reads them (module docstring)."""
    c = m.confidence
    if c.enabled and c.apply != "score":
        raise ConfigError(
            f"model.confidence.apply={c.apply!r}: FAMNet's confidence multiplies the volume it "
            "weights (SGNet's form); use model.confidence.apply=score with model.network=famnet"
        )
    if c.target == "disp1":
        raise ConfigError(
            "model.confidence.target=disp1 is PSMNet's first head, which FAMNet does not have; "
            "use volume (FACV's volume, before MAA), cost (MAA's output) or auto (= volume)"
        )
    return "volume" if c.target == "auto" else c.target


def build_realtime(cfg: Config) -> nn.Module:
    """The real-time network that ``cfg.model.network`` names (module docstring)."""
    m = cfg.model
    if m.network not in OWN_SECTION:
        raise ConfigError(
            f"model.network={m.network!r} is not a real-time network; valid: "
            f"{', '.join(OWN_SECTION)} (stereo_net is built by build_model)"
        )
    stray = stereo_net_keys_set(m)
    if stray:
        log.warning(
            "model.network=%s ignores %s (keys of the PSMNet/GwcNet StereoNet); its own sizes "
            "are under %s",
            m.network,
            ", ".join(stray),
            OWN_SECTION[m.network],
        )
    if m.network == "famnet":
        f = m.famnet
        return FAMNet(
            max_disp=m.max_disp,
            width=m.width,
            topk=f.topk,
            groups=f.groups,
            group_channels=f.group_channels,
            concat_channels=f.concat_channels,
            volume_channels=f.volume_channels,
            pyramid_channels=f.pyramid_channels,
            facv_reduction=f.facv_reduction,
            maa_channels=tuple(f.maa_channels),
            reduction=f.reduction,
            spatial_kernel=f.spatial_kernel,
            num_classes=_num_classes(cfg),
            semantic_channels=f.semantic_channels,
            semantic_pool_sizes=tuple(m.semantic.pool_sizes),
            confidence=m.confidence.enabled,
            confidence_mode=m.confidence.mode,
            confidence_channels=m.confidence.channels,
            confidence_target=_famnet_confidence_target(m),
            residual=m.residual.enabled,
            refinement=f.refinement.enabled,
            refinement_channels=f.refinement.channels,
            refinement_dilations=tuple(f.refinement.dilations),
            refinement_warp_error=f.refinement.warp_error,
            pretrained=m.encoder.pretrained,
        )
    on = [k for k, v in (("model.semantic.enabled", m.semantic.enabled),
                         ("model.confidence.enabled", m.confidence.enabled),
                         ("model.residual.enabled", m.residual.enabled)) if v]  # fmt: skip
    if on:
        raise ConfigError(
            f"model.network=fastgfm has no semantic branch, confidence or residual module; "
            f"set {', '.join(f'{k}=false' for k in on)} (SGNet's modules are on "
            "model.network=famnet)"
        )
    if m.encoder.pretrained:
        raise ConfigError(
            "model.encoder.pretrained: Fast-GFM's GFM encoder (MobileNetV2 blocks with SE and "
            "dilations) has no ImageNet weights; the file is for model.network=famnet"
        )
    g = m.fastgfm
    return FastGFM(
        max_disp=m.max_disp,
        width=m.width,
        groups=g.groups,
        concat_channels=g.concat_channels,
        guide_channels=g.guide_channels,
        guide_hourglasses=g.guide_hourglasses,
        channels=g.channels,
        num_hourglasses=g.num_hourglasses,
        topk=g.topk,
        upsampling=g.upsampling,
        se_reduction=g.se_reduction,
        dilations=tuple(g.dilations),
        feature_modulation=m.feature_modulation.type,
        modulation_args={
            "reduction": m.feature_modulation.reduction,
            "combine": m.feature_modulation.combine,
        },
    )
