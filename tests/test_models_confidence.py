"""SGNet's confidence module reaches the final disparity: on every backbone and target, in
every shipped config that switches it on; ``apply=log`` always suppresses, ``score`` (the
paper's product) can raise a negative score's probability."""

import math
from pathlib import Path

import pytest
import torch
import yaml

from semstereo.analysis.ablation.grid import load_grid
from semstereo.config import Config, load_config
from semstereo.errors import ConfigError
from semstereo.models import StereoNet, build_model
from semstereo.models.confidence import confidence_weighting

ROOT = Path(__file__).resolve().parents[1]
TINY = dict(width=0.25, max_disp=16, spp_pool_sizes=[8, 4, 2, 1])
# a shipped config at test size: every reading (backbone, volume, aggregation, target, apply,
# regression) is the config's own; only widths, the range and the pooling kernels shrink
SMALL = [
    "model.width=0.125",
    "model.max_disp=16",
    "model.spp_pool_sizes=[4,2,1,1]",
    "model.semantic.channels=16",
    "model.confidence.channels=4",
]
# the real-time networks at width 1/8 and 4 candidates are too small for a random init to say
# much (FAMNet + SGNet moved disp by 0.03 px there, 0.17 px at this size)
SMALL_REALTIME = ["model.width=0.25", "model.max_disp=32"]
TOLERANCE = 0.05  # pixels: the old GwcNet wiring changed the final disparity by exactly 0


def _pair(h=32, w=64, seed=0):
    g = torch.Generator().manual_seed(seed)
    return torch.randn(1, 3, h, w, generator=g), torch.randn(1, 3, h, w, generator=g)


def _logit(p):
    return math.log(p / (1 - p))


def _perturbed_change(model: torch.nn.Module) -> float:
    """Max |disp change| (px, eval mode) when only the confidence module's weights move."""
    model.eval()
    left, right = _pair()
    g = torch.Generator().manual_seed(7)
    with torch.no_grad():
        before = model(left, right)["disp"]
        for p in model.confidence.parameters():
            p.add_(torch.randn(p.shape, generator=g))
        after = model(left, right)["disp"]
    return (after - before).abs().max().item()


# ------------------------------------------------------------------------ the sign problem
def test_score_can_raise_a_negative_score_and_log_always_suppresses():
    # two candidates with scores -2 and 0; confidence 0.1 on the first, 1 on the second
    scores = torch.tensor([-2.0, 0.0]).view(1, 1, 2, 1, 1)
    logits = torch.tensor([_logit(0.1), 30.0]).view(1, 1, 2, 1, 1)  # sigmoid(30) = 1 - 1e-13
    plain = torch.softmax(scores, 2)[0, 0, 0, 0, 0].item()
    assert plain == pytest.approx(1 / (1 + math.e**2))  # 0.119
    score = torch.softmax(confidence_weighting(logits, "score")(scores), 2)[0, 0, 0, 0, 0]
    log = torch.softmax(confidence_weighting(logits, "log")(scores), 2)[0, 0, 0, 0, 0]
    # score: softmax(-0.2, 0): the low confidence *raised* the candidate from 0.119 to 0.450
    assert score.item() == pytest.approx(1 / (1 + math.exp(0.2)))
    # log: softmax(-2 + log 0.1, 0) = 0.1 e^-2 / (0.1 e^-2 + 1) = 0.0134, lowered
    assert log.item() == pytest.approx(0.1 * math.exp(-2) / (0.1 * math.exp(-2) + 1))
    assert score.item() > plain > log.item()
    # a positive score is suppressed either way: scores 2 and 0 -> 0.881 before
    pos = torch.tensor([2.0, 0.0]).view(1, 1, 2, 1, 1)
    before = torch.softmax(pos, 2)[0, 0, 0, 0, 0].item()
    for apply in ("score", "log"):
        after = torch.softmax(confidence_weighting(logits, apply)(pos), 2)[0, 0, 0, 0, 0]
        assert after.item() < before


def test_log_equals_weighting_the_probabilities_and_renormalising():
    g = torch.Generator().manual_seed(0)
    scores = torch.randn(2, 1, 6, 3, 4, generator=g, dtype=torch.float64)
    logits = torch.randn(2, 1, 6, 3, 4, generator=g, dtype=torch.float64) * 3
    c = torch.sigmoid(logits)
    p = torch.softmax(scores, 2)
    want = p * c / (p * c).sum(2, keepdim=True)
    got = torch.softmax(confidence_weighting(logits, "log")(scores), 2)
    torch.testing.assert_close(got, want)
    # and log(c) stays finite where c itself rounds to 0 in float32
    tiny = confidence_weighting(torch.tensor([-200.0]), "log")(torch.tensor([0.0]))
    assert tiny.item() == pytest.approx(-200.0)


# ------------------------------------------------------------------------ targets in the model
def _capture(module, store, key, *, inputs=False):
    def hook(mod, args, output):
        store.setdefault(key, []).append(args[0] if inputs else output)

    return module.register_forward_hook(hook)


@pytest.mark.parametrize("apply", ["score", "log"])
def test_cost_target_weights_every_head_cost_once(apply):
    torch.manual_seed(0)
    model = StereoNet(
        backbone="gwcnet", cost_volume="gwc_concat", num_classes=3, confidence=True,
        confidence_target="cost", confidence_apply=apply, **TINY,
    ).train()  # fmt: skip
    seen: dict = {}
    hooks = [
        _capture(model.aggregation, seen, "raw"),
        _capture(model.head, seen, "head_in", inputs=True),
        _capture(model.confidence, seen, "logits"),  # the model asks for the logits
    ]
    left, right = _pair()
    with torch.no_grad():
        model(left, right)
    for h in hooks:
        h.remove()
    raw, heads = seen["raw"][0], seen["head_in"]
    assert len(raw) == len(heads) == 4  # disp0..disp3
    torch.testing.assert_close(seen["logits"][0], _logits_of(model, left, right))
    conf = torch.sigmoid(seen["logits"][0])
    for r, h in zip(raw, heads):
        want = r * conf if apply == "score" else r + torch.log(conf)
        torch.testing.assert_close(h, want, atol=1e-4, rtol=1e-4)


def _logits_of(model, left, right):
    with torch.no_grad():
        enc_l, enc_r = model.encoder(left), model.encoder(right)
        match_l = model.features(enc_l["quarter"])["match"]
        match_r = model.features(enc_r["quarter"])["match"]
        _, sem_l = model.semantic(enc_l["quarter"])
        _, sem_r = model.semantic(enc_r["quarter"])
        return model.confidence.logits(match_l, match_r, sem_l, sem_r, 4)


def test_volume_target_weights_the_volume_the_aggregation_reads():
    torch.manual_seed(0)
    model = StereoNet(
        backbone="gwcnet", cost_volume="gwc_concat", num_classes=3, confidence=True,
        confidence_target="volume", **TINY,
    ).eval()  # fmt: skip
    seen: dict = {}
    hooks = [
        _capture(model.cost_volume, seen, "volume"),
        _capture(model.aggregation, seen, "agg_in", inputs=True),
    ]
    left, right = _pair()
    with torch.no_grad():
        out = model(left, right)
    for h in hooks:
        h.remove()
    volume, _ = seen["volume"][0]
    # 32x64 input, max_disp 16: nothing is padded, so the output map is the whole map
    torch.testing.assert_close(seen["agg_in"][0], volume * out["confidence"])


@pytest.mark.parametrize(
    "kw, target",
    [
        (dict(backbone="psmnet"), "disp1"),
        (dict(backbone="psmnet"), "cost"),
        (dict(backbone="psmnet"), "volume"),
        (dict(backbone="gwcnet", cost_volume="gwc"), "cost"),
        (dict(backbone="gwcnet", cost_volume="gwc_concat"), "volume"),
        (dict(backbone="gwcnet", cost_volume="cfv", num_hourglasses=0), "volume"),
        (dict(backbone="psmnet", cost_volume="correlation", aggregation="gwcnet"), "cost"),
    ],
)
def test_every_target_changes_the_final_disparity(kw, target):
    torch.manual_seed(0)
    model = StereoNet(num_classes=3, confidence=True, confidence_target=target, **TINY, **kw)
    assert model.confidence_target == target
    assert _perturbed_change(model) > TOLERANCE


def test_a_certain_confidence_is_the_identity_on_every_target():
    # c = 1 everywhere (conv3 silenced, a large bias): every target leaves the model without
    # the module unchanged; log adds log 1 = 0
    left, right = _pair()
    for kw, target, apply in [
        (dict(backbone="psmnet"), "disp1", "score"),
        (dict(backbone="psmnet"), "cost", "log"),
        (dict(backbone="gwcnet", cost_volume="gwc_concat"), "volume", "score"),
        (dict(backbone="gwcnet", cost_volume="gwc_concat"), "cost", "log"),
    ]:
        torch.manual_seed(0)
        plain = StereoNet(num_classes=3, **TINY, **kw).eval()
        model = StereoNet(
            num_classes=3, confidence=True, confidence_target=target, confidence_apply=apply,
            **TINY, **kw,
        ).eval()  # fmt: skip
        missing, unexpected = model.load_state_dict(plain.state_dict(), strict=False)
        assert unexpected == [] and all(k.startswith("confidence.") for k in missing)
        torch.nn.init.zeros_(model.confidence.conv3.weight)
        torch.nn.init.constant_(model.confidence.conv3.bias, 60.0)
        with torch.no_grad():
            want, got = plain(left, right)["disp"], model(left, right)["disp"]
        torch.testing.assert_close(got, want, atol=1e-4, rtol=0)


def test_auto_target_and_the_choices_that_cannot_work():
    common = dict(num_classes=3, confidence=True, **TINY)
    assert StereoNet(backbone="psmnet", **common).confidence_target == "disp1"
    gwc = dict(backbone="gwcnet", cost_volume="gwc")
    assert StereoNet(**gwc, **common).confidence_target == "volume"
    assert StereoNet(aggregation="gwcnet", **common).confidence_target == "volume"
    with pytest.raises(ConfigError, match=r"target=disp1: the gwcnet aggregation"):
        StereoNet(**gwc, confidence_target="disp1", **common)
    with pytest.raises(ConfigError, match=r"apply=log.*target=volume"):
        StereoNet(**gwc, confidence_apply="log", **common)  # auto -> volume
    with pytest.raises(ConfigError, match=r"model\.confidence\.target must be one of"):
        StereoNet(confidence_target="head", **common)
    with pytest.raises(ConfigError, match=r"model\.confidence\.apply must be one of"):
        StereoNet(confidence_apply="probability", **common)
    assert StereoNet(**gwc, confidence_apply="log", confidence_target="cost", **common)


# ------------------------------------------------------------------------ every shipped config
def _configs_with_confidence() -> dict[str, Config]:
    """Every run config and every ablation-grid variant under configs/ with the module on."""
    found: dict[str, Config] = {}
    for f in sorted((ROOT / "configs").rglob("*.yaml")):
        name = f.relative_to(ROOT / "configs").as_posix()
        if "variants" in (yaml.safe_load(f.read_text()) or {}):
            grid = load_grid(f, SMALL)
            if any(c.model.network != "stereo_net" for c in grid.configs.values()):
                grid = load_grid(f, [*SMALL, *SMALL_REALTIME])
            for variant, cfg in grid.configs.items():
                found[f"{name}:{variant}"] = cfg
        else:
            cfg = load_config(f, SMALL)
            if cfg.model.network != "stereo_net":
                cfg = load_config(f, [*SMALL, *SMALL_REALTIME])
            found[name] = cfg
    return {k: c for k, c in found.items() if c.model.confidence.enabled}


CONFIGS = _configs_with_confidence()


def test_the_walk_finds_every_backbone_and_the_gwcnet_rows():
    stereo = [c for c in CONFIGS.values() if c.model.network == "stereo_net"]
    assert {c.model.backbone for c in stereo} == {"psmnet", "gwcnet"}
    assert {c.model.network for c in CONFIGS.values()} == {"stereo_net", "famnet"}
    for name in (
        "sgnet/vkitti2_psmnet_sgnet.yaml", "sgnet/vkitti2_gwcnet_sgnet.yaml",
        "sgnet/vkitti2_facv_sgnet.yaml", "sgnet/vkitti2_cfv_sgnet.yaml",
        "dfmnet/vkitti2_dfmnet_sgnet.yaml", "demo.yaml", "famnet/famnet_sgnet.yaml",
        "ablations/cost_volumes.yaml:gwc_concat", "ablations/cost_volumes.yaml:FACV",
        "ablations/cost_volumes.yaml:CFV",
    ):  # fmt: skip
        assert name in CONFIGS, name


@pytest.mark.parametrize("name", sorted(CONFIGS))
def test_every_shipped_confidence_config_changes_the_final_disparity(name):
    torch.manual_seed(0)
    model = build_model(CONFIGS[name])
    assert model.confidence is not None
    change = _perturbed_change(model)
    assert change > TOLERANCE, f"{name}: {model.confidence_target} moved disp by {change} px"


def test_facv_config_is_famnet_top2_at_quarter_resolution():
    cfg = load_config(ROOT / "configs/sgnet/vkitti2_facv_sgnet.yaml", SMALL)
    model = build_model(cfg)
    assert model.head.resolution == "quarter" and model.head.upsampling == "convex"
    assert model.head.regression.k == 2 and model.num_disparities == 4
    assert model.confidence_target == "volume"
