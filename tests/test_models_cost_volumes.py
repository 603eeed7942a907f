"""Vectorised cost-volume builders equal the loop-over-disparity references (values and
gradients), including the chunked paths, tiny widths (W < D) and combined volumes."""

import pytest
import torch

import semstereo.models.cost_volume_kernels as kernels
import semstereo.models.cost_volumes as cv
from semstereo.errors import ConfigError
from semstereo.models.cost_volume_reference import (
    concat_volume_loop,
    correlation_volume_loop,
    gwc_volume_loop,
)
from semstereo.models.tracing import export_mode
from semstereo.registry import COST_VOLUMES

# (B, C, H, W, D, G): W divisible by 16, 8, 4 and by nothing; D > W; D = 1
SHAPES = [
    (2, 16, 5, 16, 4, 4),
    (1, 8, 3, 7, 9, 2),
    (2, 12, 4, 24, 16, 3),
    (1, 4, 2, 3, 6, 1),
    (2, 40, 3, 20, 7, 40),
    (1, 8, 4, 8, 1, 2),
]


def _pair(b, c, h, w, dtype=torch.float64, seed=0):
    g = torch.Generator().manual_seed(seed)
    left = torch.randn(b, c, h, w, generator=g, dtype=dtype, requires_grad=True)
    right = torch.randn(b, c, h, w, generator=g, dtype=dtype, requires_grad=True)
    return left, right


def _check(fast, slow, left, right, atol=1e-12):
    v_fast, v_slow = fast(left, right), slow(left, right)
    assert v_fast.shape == v_slow.shape
    torch.testing.assert_close(v_fast, v_slow, atol=atol, rtol=0)
    grad = torch.randn_like(v_slow)
    g_fast = torch.autograd.grad(v_fast, (left, right), grad)
    g_slow = torch.autograd.grad(v_slow, (left, right), grad)
    for a, b in zip(g_fast, g_slow):
        torch.testing.assert_close(a, b, atol=atol, rtol=0)


@pytest.mark.parametrize("shape", SHAPES)
def test_concat_equals_loop(shape):
    b, c, h, w, d, _ = shape
    left, right = _pair(b, c, h, w)
    _check(
        lambda x, y: cv.build_concat_volume(x, y, d),
        lambda x, y: concat_volume_loop(x, y, d),
        left,
        right,
    )


@pytest.mark.parametrize("shape", SHAPES)
def test_gwc_equals_loop(shape):
    b, c, h, w, d, g = shape
    left, right = _pair(b, c, h, w, seed=1)
    _check(
        lambda x, y: cv.build_gwc_volume(x, y, d, g),
        lambda x, y: gwc_volume_loop(x, y, d, g),
        left,
        right,
    )


@pytest.mark.parametrize("shape", SHAPES)
def test_correlation_equals_loop(shape):
    b, c, h, w, d, _ = shape
    left, right = _pair(b, c, h, w, seed=2)
    _check(
        lambda x, y: cv.build_correlation_volume(x, y, d),
        lambda x, y: correlation_volume_loop(x, y, d),
        left,
        right,
    )


@pytest.mark.parametrize("budget", [1, 150, 700, 5000])
def test_gwc_chunked_paths_equal_loop(monkeypatch, budget):
    # budget 1: one row per chunk; 150/700: several rows of a plane; 5000: several planes
    monkeypatch.setattr(kernels, "_BUDGET_OVERRIDE", budget)
    for b, c, h, w, d, g in [(2, 12, 7, 16, 6, 3), (1, 8, 5, 12, 9, 4)]:
        per_row = 2 * (c // g) * w + w * (kernels._tile_size(w, c // g) + d - 1)
        chunks = list(kernels._chunks(b, g, h, per_row, max(budget, per_row)))
        assert len(chunks) >= 1
        left, right = _pair(b, c, h, w, seed=budget)
        _check(
            lambda x, y, d=d, g=g: cv.build_gwc_volume(x, y, d, g),
            lambda x, y, d=d, g=g: gwc_volume_loop(x, y, d, g),
            left,
            right,
        )


def test_chunk_plans_cover_every_row_once():
    for per_row, budget in [(10, 10), (10, 35), (10, 100), (10, 10_000)]:
        seen = []
        for b, p0, p1, y0, y1 in kernels._chunks(2, 3, 5, per_row, budget):
            assert (p1 - p0 == 1) or (y0, y1) == (0, 5)
            seen += [(b, p, y) for p in range(p0, p1) for y in range(y0, y1)]
        assert sorted(seen) == [(b, p, y) for b in range(2) for p in range(3) for y in range(5)]


def test_combined_volume_is_the_channel_concatenation():
    left, right = _pair(2, 12, 4, 16, seed=3)
    cat_l, cat_r = _pair(2, 5, 4, 16, seed=4)

    def fast(x, y):
        parts = [("gwc", x, y, 1), ("gwc", x, y, 4), ("concat", cat_l, cat_r)]
        return cv.build_volume(parts, 6)

    def slow(x, y):
        return torch.cat(
            [
                correlation_volume_loop(x, y, 6),
                gwc_volume_loop(x, y, 6, 4),
                concat_volume_loop(cat_l, cat_r, 6),
            ],
            1,
        )

    _check(fast, slow, left, right)
    v = fast(left, right)
    assert v.shape == (2, 1 + 4 + 10, 6, 4, 16)
    g = torch.autograd.grad(v.sum(), (cat_l, cat_r))
    g_ref = torch.autograd.grad(slow(left, right).sum(), (cat_l, cat_r))
    for a, b in zip(g, g_ref):
        torch.testing.assert_close(a, b)


def test_hand_computed_values_and_zero_columns():
    # one channel, one row: left = [1, 2, 3, 4], right = [10, 20, 30, 40]
    left = torch.tensor([1.0, 2, 3, 4]).view(1, 1, 1, 4)
    right = torch.tensor([10.0, 20, 30, 40]).view(1, 1, 1, 4)
    corr = cv.build_correlation_volume(left, right, 3)[0, 0, :, 0]
    expected = torch.tensor([[10.0, 40, 90, 160], [0, 20, 60, 120], [0, 0, 30, 80]])
    assert torch.equal(corr, expected)
    cat = cv.build_concat_volume(left, right, 3)[0, :, :, 0]  # [2, D, W]
    assert torch.equal(cat[0], torch.tensor([[1.0, 2, 3, 4], [0, 2, 3, 4], [0, 0, 3, 4]]))
    assert torch.equal(cat[1], torch.tensor([[10.0, 20, 30, 40], [0, 10, 20, 30], [0, 0, 10, 20]]))


def test_garbage_never_leaks(monkeypatch):
    # empty buffers full of NaN: every column x < d must still come out exactly zero
    real_empty = torch.Tensor.new_empty

    def nan_empty(self, *size, **kw):
        return real_empty(self, *size, **kw).fill_(float("nan"))

    monkeypatch.setattr(torch.Tensor, "new_empty", nan_empty)
    left, right = _pair(1, 6, 3, 8, dtype=torch.float32, seed=5)
    for v in (
        cv.build_concat_volume(left, right, 5),
        cv.build_gwc_volume(left, right, 5, 3),
    ):
        assert torch.isfinite(v).all()
        for d in range(5):
            assert torch.count_nonzero(v[:, :, d, :, :d]) == 0


def test_float32_matches_loop_and_no_grad_path():
    left, right = _pair(2, 32, 6, 32, dtype=torch.float32, seed=6)
    with torch.no_grad():
        fast = cv.build_gwc_volume(left, right, 12, 8)
    assert not fast.requires_grad
    torch.testing.assert_close(fast, gwc_volume_loop(left, right, 12, 8), atol=1e-6, rtol=1e-5)


def test_bad_inputs_say_what_is_wrong():
    left, right = _pair(1, 10, 2, 8)
    with pytest.raises(ConfigError, match="groups"):
        cv.build_gwc_volume(left, right, 4, 4)
    with pytest.raises(ValueError, match="same shape"):
        cv.build_concat_volume(left, right[:, :5], 4)
    with pytest.raises(ValueError, match="num_disparities"):
        cv.build_concat_volume(left, right, 0)


def test_registered_volumes_shapes():
    names = set(COST_VOLUMES.names())
    assert {"concat", "gwc", "gwc_concat", "correlation", "facv", "cfv"} <= names
    b, h, w, d = 2, 4, 16, 8
    feats = {
        "gwc": torch.randn(b, 80, h, w),
        "concat": torch.randn(b, 8, h, w),
        "half": torch.randn(b, 8, 2 * h, 2 * w),
    }
    feats["match"] = feats["concat"]
    kwargs = dict(gwc_channels=80, concat_channels=8, half_channels=8, groups=40, channels=8)
    expected = {"concat": 16, "gwc": 40, "gwc_concat": 56, "correlation": 1, "facv": 8, "cfv": 16}
    for name, channels in expected.items():
        module = COST_VOLUMES.get(name)(**kwargs)
        volume, extras = module(feats, {k: v.flip(-1) for k, v in feats.items()}, d)
        assert module.out_channels == channels
        assert volume.shape == (b, channels, d, h, w), name
        if name == "cfv":
            assert extras["guide"].shape == (b, 1, d, h, w)
        else:
            assert extras == {}


@pytest.mark.parametrize("shape", SHAPES)
def test_traceable_volume_equals_the_kernels(shape):
    # export mode's builders (plain ops) against the in-place kernels: values and gradients
    b, c, h, w, d, g = shape
    left, right = _pair(b, c, h, w, seed=9)

    def parts(x, y):
        return [("gwc", x, y, 1), ("gwc", x, y, g), ("concat", x, y)]

    _check(
        lambda x, y: cv.build_volume(parts(x, y), d),
        lambda x, y: cv.traceable_volume(parts(x, y), d),
        left,
        right,
    )


@pytest.mark.filterwarnings("ignore::FutureWarning", "ignore::torch.jit.TracerWarning")
def test_export_mode_and_tracing_select_the_traceable_builders(monkeypatch):
    def refuse(*args):
        raise AssertionError("the in-place kernels ran during a capture")

    left, right = _pair(1, 4, 2, 6, seed=10)
    expected = gwc_volume_loop(left, right, 3, 2)
    monkeypatch.setattr(kernels.VolumeFunction, "apply", refuse)
    with export_mode():
        torch.testing.assert_close(cv.build_gwc_volume(left, right, 3, 2), expected)
    traced = torch.jit.trace(
        lambda x, y: cv.build_gwc_volume(x, y, 3, 2),
        (left.detach(), right.detach()),
        check_trace=False,  # the check re-runs it eagerly
    )
    torch.testing.assert_close(traced(left, right), expected)
    with pytest.raises(AssertionError, match="in-place kernels"):
        cv.build_gwc_volume(left, right, 3, 2)  # eager again after the block
