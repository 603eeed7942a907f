"""Typed, strict configuration.

One tree of dataclasses describes every key a run can set. A YAML file (read with
``yaml.safe_load`` only) fills it; ``key=value`` overrides from the command line come last.

* An unknown key, or a value of the wrong type, is a :class:`ConfigError` that names the
  dotted key and the file (or the command-line override) it came from; an unknown key also
  lists the valid keys at its level.
* One level of inheritance: a file may say ``base: other.yaml`` (relative to itself); the
  base may not have a base of its own. Mappings merge key by key, lists replace.
* Overrides are dotted paths, typed by the schema: ``train.max_steps=10``,
  ``model.confidence.enabled=false``, ``train.optimizer.lr=1e-4``,
  ``data.train.0.root=/data/vkitti2`` (an integer picks a list item, also of a list that is
  only a default), ``loss.disp_weights=[0.5,0.7,1.0]`` (lists and mappings are parsed as
  YAML), ``loss.boundary.exclude_classes=null``. A ``str`` key keeps its text (``name=123``).
* Float fields accept ``1e-3`` written without a dot (YAML 1.1 would read it as a string).

``Config`` is the root. :func:`load_config` builds one; :func:`save_config` writes the
resolved tree (no ``base:``) so a run folder and a checkpoint always hold the whole config.

The schema below is plain dataclasses. Validation is pydantic v2's, through
:mod:`semstereo.typed_config` (which says why pydantic and not OmegaConf); the same rules
and messages serve any other dataclass schema through :func:`load_typed` (the ablation grid
file). Programs build overrides with :class:`Override` (an already-typed value and the name
of its source for messages) or :func:`parse_override` (command-line text).
"""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import yaml

from semstereo.config_classical import BaselinesConfig
from semstereo.errors import ConfigError
from semstereo.osutil import atomic_write_text
from semstereo.typed_config import (
    Override,
    Sources,
    apply_override,
    load_raw,
    load_typed,
    override_from_text,
)

IMAGENET_MEAN = [0.485, 0.456, 0.406]
IMAGENET_STD = [0.229, 0.224, 0.225]


# --------------------------------------------------------------------------------------
# schema
# --------------------------------------------------------------------------------------


@dataclass
class DatasetSpec:
    """One dataset of a training or evaluation set.

    ``root`` empty means ``$SEMSTEREO_DATA/<name>``. Keys that a dataset does not use are
    ignored by it (each dataset's docstring lists the ones it reads).
    """

    name: str = "vkitti2"
    root: str = ""
    split: str = "train"
    # Virtual KITTI 2; empty = not set: 15-deg-left (SGNet's) for train/val/test, and for
    # split all every variation found under the root
    variations: list[str] = field(default_factory=list)
    scenes: list[str] = field(default_factory=list)
    # generate the embedded synthetic data (``data.synthetic``) at ``root`` if it is missing
    synthesize: bool = False
    # KITTI 2015: root of the KITTI semantics benchmark when it is not under ``root``
    semantic_root: str = ""
    # Scene Flow
    render_pass: Literal["finalpass", "cleanpass"] = "finalpass"
    subsets: list[str] = field(default_factory=list)
    # MiddEval3 resolution
    resolution: Literal["Q", "H", "F"] = "Q"
    # keep the first N samples (0 = all) and repeat the set N times (for mixing)
    max_samples: int = 0
    repeat: int = 1


# the harder variant's knobs (data/synthetic/hard.py) and their ranges; 0 = off
HARD_SYNTH_RANGES: dict[str, tuple[float, float]] = {
    "low_texture": (0.0, 1.0),
    "reflective": (0.0, 1.0),
    "illumination": (0.0, 0.5),
    "noise": (0.0, 20.0),
    "repeated": (0.0, 1.0),
}


@dataclass
class HardSynthConfig:
    """The harder variant of the synthetic scenes (data/synthetic/hard.py, docs/synthetic.md):
    what semantics is said to fix, for every class and both splits alike. All 0 (the
    default): the default generator, byte for byte."""

    low_texture: float = 0.0  # share of every surface's texture contrast removed, 0-1
    reflective: float = 0.0  # strength of the sky's mirror image on vehicles, 0-1
    illumination: float = 0.0  # per-view exposure gain and brightness-ramp spread, 0-0.5
    noise: float = 0.0  # Gaussian sensor noise per view, grey levels, 0-20
    repeated: float = 0.0  # share of facades with 0.3-0.6 m cladding ribs, 0-1


@dataclass
class SynthConfig:
    """The embedded synthetic street scenes (Virtual KITTI 2 format), see data/synthetic/."""

    # 8 streets x 20 frames x 2 variations = 320 stereo frames (Scene02 = the val split):
    # varied enough for the demo, generated in about 20 s on 2 idle CPU cores (BENCHMARKS.md)
    scenes: int = 8
    frames_per_scene: int = 20
    size: list[int] = field(default_factory=lambda: [128, 384])  # H, W
    seed: int = 0
    variations: list[str] = field(default_factory=lambda: ["clone", "15-deg-left"])
    hard: HardSynthConfig = field(default_factory=HardSynthConfig)


@dataclass
class AugmentConfig:
    """Training-time transforms (data/transforms.py)."""

    crop_size: list[int] = field(default_factory=lambda: [256, 512])  # H, W; [] = no crop
    photometric: bool = True
    asymmetric: bool = True  # draw photometric changes independently for left and right
    brightness: float = 0.3
    contrast: float = 0.3
    saturation: float = 0.3
    hue: float = 0.05
    gamma: list[float] = field(default_factory=lambda: [0.9, 1.1])
    photometric_prob: float = 0.8
    scale_range: list[float] = field(default_factory=lambda: [1.0, 1.0])  # [1, 1] = off
    scale_prob: float = 0.0


@dataclass
class DataConfig:
    label_set: str = "vkitti2"
    train: list[DatasetSpec] = field(default_factory=lambda: [DatasetSpec()])
    val: list[DatasetSpec] = field(default_factory=list)
    augment: AugmentConfig = field(default_factory=AugmentConfig)
    mean: list[float] = field(default_factory=lambda: list(IMAGENET_MEAN))
    std: list[float] = field(default_factory=lambda: list(IMAGENET_STD))
    num_workers: int = 2
    pin_memory: bool = True
    synthetic: SynthConfig = field(default_factory=SynthConfig)


@dataclass
class FACVConfig:
    """FAMNet's fusion attention-based cost volume (models/facv.py; the paper gives no sizes)."""

    channels: int = 32  # channels of the fused volume
    pyramid_channels: int = 16  # per level of the 1/2, 1/4, 1/8 attention pyramid
    reduction: int = 4  # MLP reduction of the channel reweighting


@dataclass
class CFVConfig:
    """DFMNet's cost filter volume (models/cfv.py)."""

    concat_channels: int = 32  # N: compressed features of the concatenation volume
    channels: int = 32  # channels of the guide branch's 3D convs
    guide_hourglasses: int = 1  # hourglasses of the guide branch (ACVNet: 1)


@dataclass
class CostVolumeConfig:
    type: str = "concat"  # concat | gwc | gwc_concat | correlation | facv | cfv
    groups: int = 40
    concat_channels: int = 12  # GwcNet's concat features per view (gwc_concat, facv)
    facv: FACVConfig = field(default_factory=FACVConfig)
    cfv: CFVConfig = field(default_factory=CFVConfig)


@dataclass
class AggregationConfig:
    type: str = "auto"  # auto = the backbone's own stacked hourglass
    num_hourglasses: int = 3
    # trilinear upsampling of the heads; see the Models README section
    align_corners: bool = False


@dataclass
class RegressionConfig:
    type: Literal["soft_argmin", "topk"] = "soft_argmin"
    k: int = 2
    # full: regress the cost upsampled to [max_disp, H, W] (PSMNet, GwcNet, DFMNet 3.1.3);
    # quarter: regress the D = max_disp / 4 candidates at 1/4, x4, then upsample (FAMNet 3.3,
    # DFMNet 3.2.2; top-k then picks k of the D). models/disparity_head.py
    resolution: Literal["full", "quarter"] = "full"
    upsampling: Literal["bilinear", "convex"] = "bilinear"  # quarter only; convex: FAMNet's


@dataclass
class SemanticBranchConfig:
    enabled: bool = False
    channels: int = 256
    pool_sizes: list[int] = field(default_factory=lambda: [1, 2, 3, 6])
    num_classes: int = 0  # 0 = the size of data.label_set


@dataclass
class ConfidenceConfig:
    enabled: bool = False
    mode: Literal["mul", "add", "mul_disp2", "mul_sem2"] = "mul"
    channels: int = 8  # hidden channels of its 3D convs
    # what it weights: disp1's cost (SGNet; psmnet aggregation only), every head's cost, the
    # cost volume; auto = disp1 on the psmnet aggregation, volume on the gwcnet one
    target: Literal["auto", "disp1", "cost", "volume"] = "auto"
    # score: cost x c (the paper's); log: cost + log c (always suppresses). models/confidence.py
    apply: Literal["score", "log"] = "score"


@dataclass
class FeatureModulationConfig:
    """DFMNet's DFM on the shared encoder's 1/4 map, disparity path (models/dfm.py)."""

    type: Literal["none", "dfm"] = "none"
    reduction: int = 8  # SAL's query/key channels: C / reduction
    combine: Literal["parallel", "sequential"] = "parallel"


@dataclass
class ResidualConfig:
    enabled: bool = False


@dataclass
class EncoderConfig:
    """The MobileNetV2 encoder of ``model.network: famnet`` (models/mobilenet_unet.py)."""

    # torchvision's ImageNet mobilenet_v2 state dict, a local file (tools/
    # save_mobilenet_v2_weights.py writes one); "" = random initialisation. Width 1 only.
    pretrained: str = ""


@dataclass
class RefinementConfig:
    """StereoNet's image-guided full-resolution refinement of FAMNet's upsampled disparity
    (models/refinement.py): thin structures that matching at 1/4 resolution loses."""

    enabled: bool = False
    channels: int = 32  # StereoNet's 32 (x model.width); full-resolution cost ~ its square
    dilations: list[int] = field(default_factory=lambda: [1, 2, 4, 8, 1, 1])  # one block each
    warp_error: bool = True  # also feed |I_l - W(I_r, d)|; false = StereoNet's inputs exactly


@dataclass
class FAMNetConfig:
    """FAMNet's own sizes (``model.network: famnet``; models/realtime.py). The shared keys
    ``model.max_disp``, ``width``, ``semantic`` (but ``channels``), ``confidence`` and
    ``residual`` switch SGNet's modules on it; the StereoNet sections are not read."""

    topk: int = 2  # k of the top-k regression over the max_disp / 4 candidates at 1/4
    groups: int = 8  # FACV's group-wise correlation groups
    group_channels: int = 6  # matching channels per group
    concat_channels: int = 8  # FACV's compressed concatenation features per view
    volume_channels: int = 8  # channels of the fused volume MAA aggregates
    pyramid_channels: int = 16  # per level of FACV's 1/2-1/4-1/8 attention pyramid
    facv_reduction: int = 4  # FACV's channel-attention MLP reduction
    maa_channels: list[int] = field(default_factory=lambda: [16, 32])  # MAA's 1/8, 1/16
    reduction: int = 4  # R of MAA's dual attention
    spatial_kernel: int = 7  # MAA's 1 x k x k spatial attention
    semantic_channels: int = 48  # SGNet's semantic branch on the 48-channel 1/4 map
    refinement: RefinementConfig = field(default_factory=RefinementConfig)


@dataclass
class FastGFMConfig:
    """Fast-GFM's own sizes (``model.network: fastgfm``; models/fastgfm.py). Of the shared
    keys only ``model.max_disp`` and ``width`` are read."""

    groups: int = 20  # the compact CFV's group-wise correlation groups
    concat_channels: int = 16  # N of the compact CFV's concatenation volume
    guide_channels: int = 16  # the guide branch's 3D convs
    guide_hourglasses: int = 0
    channels: int = 16  # the aggregation's 3D convs
    num_hourglasses: int = 2  # the paper's (DFMNet section 4.6)
    topk: int = 24  # the paper's K (section 4.5)
    upsampling: Literal["bilinear", "convex"] = "bilinear"  # 1/4 -> full resolution
    se_reduction: int = 16  # SE squeeze of the GFM blocks
    dilations: list[int] = field(default_factory=lambda: [1, 1, 1, 2, 2])  # per GFM stage


@dataclass
class ModelConfig:
    # stereo_net: PSMNet / GwcNet + SGNet's modules (the sections below); famnet, fastgfm:
    # the real-time networks (their own sections model.famnet / model.fastgfm)
    network: Literal["stereo_net", "famnet", "fastgfm"] = "stereo_net"
    backbone: Literal["psmnet", "gwcnet"] = "psmnet"
    max_disp: int = 192
    # channel multiplier for tiny test/demo models (1.0 = the papers' widths)
    width: float = 1.0
    spp_pool_sizes: list[int] = field(default_factory=lambda: [64, 32, 16, 8])
    cost_volume: CostVolumeConfig = field(default_factory=CostVolumeConfig)
    aggregation: AggregationConfig = field(default_factory=AggregationConfig)
    regression: RegressionConfig = field(default_factory=RegressionConfig)
    semantic: SemanticBranchConfig = field(default_factory=SemanticBranchConfig)
    confidence: ConfidenceConfig = field(default_factory=ConfidenceConfig)
    residual: ResidualConfig = field(default_factory=ResidualConfig)
    feature_modulation: FeatureModulationConfig = field(default_factory=FeatureModulationConfig)
    # weights to start from: a semstereo checkpoint or an official PSMNet/GwcNet file
    init_from: str = ""
    init_format: Literal["auto", "semstereo", "psmnet", "gwcnet_g", "gwcnet_gc"] = "auto"
    # the real-time networks' own sections (model.network famnet / fastgfm)
    encoder: EncoderConfig = field(default_factory=EncoderConfig)
    famnet: FAMNetConfig = field(default_factory=FAMNetConfig)
    fastgfm: FastGFMConfig = field(default_factory=FastGFMConfig)


@dataclass
class BoundaryLossConfig:
    """SGNet Eq. 4-5."""

    enabled: bool = False
    weight: float = 0.5
    # classes left out of m_b; None = the label set's SGNet default
    exclude_classes: list[str] | None = None


@dataclass
class SmoothLossConfig:
    """SGNet Eq. 6-7."""

    enabled: bool = False
    weight: float = 0.5
    threshold: float = 3.0  # lambda, pixels
    gradient_source: Literal["auto", "gt", "pred"] = "auto"
    # auto: a sample's mask comes from its ground truth when at least this share of its
    # pixels has valid ground truth (dense, e.g. Virtual KITTI 2), else from the prediction
    dense_fraction: float = 0.5


@dataclass
class LossConfig:
    # one weight per aggregation head, in order; with the residual module on, the last
    # weight goes to the refined output (disp4) and the last head is not supervised
    disp_weights: list[float] = field(default_factory=lambda: [0.5, 0.7, 1.0])
    guide_weight: float = 0.5  # CFV's guide disparity (DFMNet Eq. 10)
    sem_weight: float = 1.0
    smooth_l1_beta: float = 1.0
    boundary: BoundaryLossConfig = field(default_factory=BoundaryLossConfig)
    smooth: SmoothLossConfig = field(default_factory=SmoothLossConfig)


@dataclass
class OptimizerConfig:
    name: Literal["adam", "adamw", "sgd"] = "adam"
    lr: float = 1e-3
    betas: list[float] = field(default_factory=lambda: [0.9, 0.999])
    weight_decay: float = 0.0
    momentum: float = 0.9


@dataclass
class ScheduleConfig:
    """Learning rate as a pure function of the step (or epoch)."""

    name: Literal["constant", "multistep"] = "constant"
    unit: Literal["epoch", "step"] = "epoch"
    milestones: list[int] = field(default_factory=list)
    gamma: float = 0.1
    warmup_steps: int = 0


@dataclass
class TrainConfig:
    max_steps: int = 0  # 0 = no step limit
    epochs: int = 0  # 0 = no epoch limit; at least one limit must be set
    max_minutes: float = 0.0  # wall-clock budget (0 = none); a checkpoint is written at the end
    batch_size: int = 2
    optimizer: OptimizerConfig = field(default_factory=OptimizerConfig)
    schedule: ScheduleConfig = field(default_factory=ScheduleConfig)
    grad_clip: float = 0.0  # max gradient norm, 0 = off
    accum_steps: int = 1
    amp: bool = False  # bf16 autocast on CUDA; ignored on CPU
    channels_last: bool = False
    sync_bn: bool = False
    ckpt_every: int = 1000  # steps
    eval_every: int = 0  # steps; 0 = at the end of every epoch
    log_every: int = 10
    image_every: int = 500
    keep_last: int = 3
    best_metric: str = ""  # e.g. val/vkitti2/epe
    best_mode: Literal["min", "max"] = "min"
    nan_policy: Literal["stop", "skip"] = "stop"
    device: str = "auto"  # auto | cpu | cuda | cuda:N
    # intra-op CPU threads of the training process (0 = PyTorch's default, one per core).
    # With DataLoader workers on the same cores, fewer threads avoid OpenMP stalls.
    num_threads: int = 0


@dataclass
class EvalConfig:
    batch_size: int = 1
    max_images: int = 0  # 0 = all
    reduction: Literal["auto", "pixel", "image"] = "auto"
    # pixels without a predicted value: "fill" them as the KITTI devkit and score every
    # ground-truth pixel, or "skip" them: score only where the method gave a value (the
    # classical-vs-deep report's selection); density reports the coverage either way
    holes: Literal["fill", "skip"] = "fill"
    pad_multiple: int = 0  # 0 = the model's stride
    save_predictions: bool = False
    disparity_ranges: list[float] = field(default_factory=lambda: [0, 10, 20, 40, 80])
    # EPE/D1 by ground-truth distance (metres), when focal length and baseline are known
    distance_ranges: list[float] = field(default_factory=lambda: [0, 10, 20, 40, 80])
    # score only ground truth 0 < gt < max_disp: auto = the model's max_disp on Scene Flow (as
    # PSMNet's and GwcNet's evaluation), none elsewhere (the KITTI, Middlebury, ETH3D devkits)
    max_disp: Literal["auto", "none"] | int = "auto"
    # by_boundary: edges of the distance bands (px) to the nearest ground-truth class boundary;
    # the last band is open-ended (10+), a trailing .inf may be written and changes nothing
    boundary_bands: list[float] = field(default_factory=lambda: [0, 2, 5, 10])
    # sparsification: removal fractions i / steps, i = 0 .. steps - 1
    sparsification_steps: int = 50


@dataclass
class Config:
    name: str = "semstereo"
    seed: int = 0
    data: DataConfig = field(default_factory=DataConfig)
    model: ModelConfig = field(default_factory=ModelConfig)
    loss: LossConfig = field(default_factory=LossConfig)
    train: TrainConfig = field(default_factory=TrainConfig)
    eval: EvalConfig = field(default_factory=EvalConfig)
    baselines: BaselinesConfig = field(default_factory=BaselinesConfig)


# --------------------------------------------------------------------------------------
# loading
# --------------------------------------------------------------------------------------


def parse_override(item: str) -> Override:
    """``"key=value"`` from the command line -> :class:`Override`, the text typed by the
    schema's type at ``key`` (``train.optimizer.lr=1e-3`` a float, ``name=123`` the string
    ``"123"``, ``loss.disp_weights=[0.5, 1.0]`` a YAML list, ``=null`` None where allowed)."""
    return override_from_text(item, Config)


def load_config(
    path: str | os.PathLike | None = None,
    overrides: Sequence[str | Override] | Mapping[str, Any] | None = None,
) -> Config:
    """Load ``path`` (with its ``base:``), apply ``overrides`` in order; validate strictly.

    ``overrides``: ``"key=value"`` strings (parsed by :func:`parse_override`),
    :class:`Override` objects, or a mapping ``{dotted key: typed value}`` (source "overrides").
    """
    sources = Sources()
    raw: dict[str, Any] = load_raw(path, sources) if path is not None else {}
    if isinstance(overrides, str):
        raise TypeError("load_config: overrides must be a list of 'key=value' strings, not a str")
    if isinstance(overrides, Mapping):
        items = [Override(str(k), v, "overrides") for k, v in overrides.items()]
    else:
        items = [o if isinstance(o, Override) else parse_override(o) for o in overrides or ()]
    if items:
        defaults = to_dict(Config())
        for override in items:
            apply_override(raw, defaults, override, sources)
    cfg = load_typed(Config, raw, source=sources.of)
    validate(cfg)
    return cfg


def config_from_dict(data: dict[str, Any], source: str = "config mapping") -> Config:
    """Build a validated :class:`Config` from a plain mapping (e.g. one stored in a checkpoint)."""
    cfg = load_typed(Config, data, source=source)
    validate(cfg)
    return cfg


def to_dict(cfg: Any) -> Any:
    """Plain nested dicts/lists (YAML- and JSON-safe) of a config tree."""
    if dataclasses.is_dataclass(cfg):
        return {f.name: to_dict(getattr(cfg, f.name)) for f in dataclasses.fields(cfg)}
    if isinstance(cfg, (list, tuple)):
        return [to_dict(v) for v in cfg]
    if isinstance(cfg, dict):
        return {k: to_dict(v) for k, v in cfg.items()}
    return cfg


def save_config(cfg: Config, path: str | os.PathLike) -> None:
    """Write the resolved config as YAML (atomically: a kill leaves the old file or the new)."""
    atomic_write_text(path, yaml.safe_dump(to_dict(cfg), sort_keys=False, default_flow_style=None))


def validate(cfg: Config) -> None:
    """Cross-field checks that the type system cannot express."""
    m = cfg.model
    if m.max_disp <= 0 or m.max_disp % 4:
        raise ConfigError(f"model.max_disp must be a positive multiple of 4, got {m.max_disp}")
    if m.width <= 0:
        raise ConfigError(f"model.width must be positive, got {m.width}")
    if m.regression.type == "topk" and m.regression.k < 1:
        raise ConfigError(f"model.regression.k must be >= 1, got {m.regression.k}")
    if m.confidence.enabled and not m.semantic.enabled:
        raise ConfigError(
            "model.confidence.enabled needs model.semantic.enabled "
            "(it correlates semantic features)"
        )
    if m.residual.enabled and not m.semantic.enabled:
        raise ConfigError(
            "model.residual.enabled needs model.semantic.enabled "
            "(it uses the semantic probabilities)"
        )
    t = cfg.train
    for name in ("batch_size", "accum_steps", "keep_last"):
        if getattr(t, name) < 1:
            raise ConfigError(f"train.{name} must be >= 1, got {getattr(t, name)}")
    for name in ("max_steps", "epochs", "ckpt_every", "eval_every", "log_every", "image_every",
                 "num_threads"):  # fmt: skip
        if getattr(t, name) < 0:
            raise ConfigError(f"train.{name} must be >= 0, got {getattr(t, name)}")
    e = cfg.eval
    if isinstance(e.max_disp, int) and e.max_disp <= 0:
        raise ConfigError(
            f"eval.max_disp must be auto, none or a positive number, got {e.max_disp}"
        )
    if e.sparsification_steps < 1:
        raise ConfigError(f"eval.sparsification_steps must be >= 1, got {e.sparsification_steps}")
    a = cfg.data.augment
    if a.crop_size and (len(a.crop_size) != 2 or min(a.crop_size) <= 0):
        raise ConfigError(f"data.augment.crop_size must be [H, W] or [], got {a.crop_size}")
    if len(a.scale_range) != 2 or not 0 < a.scale_range[0] <= a.scale_range[1]:
        raise ConfigError(f"data.augment.scale_range must be [min, max], got {a.scale_range}")
    if len(cfg.data.mean) != 3 or len(cfg.data.std) != 3:
        raise ConfigError("data.mean and data.std need three values (R, G, B)")
    s = cfg.data.synthetic
    if len(s.size) != 2 or min(s.size) <= 0:
        raise ConfigError(f"data.synthetic.size must be [H, W], got {s.size}")
    for key, (lo, hi) in HARD_SYNTH_RANGES.items():
        value = getattr(s.hard, key)
        if not lo <= value <= hi:
            raise ConfigError(
                f"data.synthetic.hard.{key} must be in [{lo:g}, {hi:g}] (0 = off), got {value}"
            )
    for group in ("train", "val"):
        for i, spec in enumerate(getattr(cfg.data, group)):
            if spec.repeat < 1 or spec.max_samples < 0:
                raise ConfigError(f"data.{group}.{i}: repeat must be >= 1 and max_samples >= 0")


def data_root(spec: DatasetSpec) -> Path:
    """The dataset's root: ``spec.root`` or ``$SEMSTEREO_DATA/<name>`` (``~`` expanded)."""
    if spec.root:
        return Path(os.path.expandvars(os.path.expanduser(spec.root)))
    base = os.environ.get("SEMSTEREO_DATA")
    if not base:
        raise ConfigError(
            f"dataset {spec.name!r} has no root: set its 'root' key in the config "
            f"or the SEMSTEREO_DATA environment variable"
        )
    return Path(os.path.expanduser(base)) / spec.name
