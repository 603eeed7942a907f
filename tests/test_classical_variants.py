"""The report's classical variants: hand-worked inputs, the coarse-to-fine refinement against
its slow twin, every method on a known shift, and OpenCV's narrow-image limits at the
boundary (probed in a subprocess: one side of a boundary crashes OpenCV)."""

from __future__ import annotations

import dataclasses
import json
import subprocess
import sys
import textwrap

import cv2
import numpy as np
import pytest

from semstereo.classical import clamp_num_disparities, min_width, run_classical
from semstereo.classical.coarse_to_fine_reference import refine_coarse_to_fine_reference
from semstereo.classical.variants import (
    MATCHERS,
    VARIANTS,
    fine_offsets,
    hybrid_features,
    overlay_edges,
    refine_coarse_to_fine,
    sobel_magnitude,
    sobel_step_gain,
)
from semstereo.cli import main
from semstereo.config_classical import BaselinesConfig, SobelConfig
from semstereo.errors import ConfigError, DataError
from semstereo.registry import CLASSICAL_METHODS

from data_fixtures import make_kitti2015

VARIANT_METHODS = [f"{m}_{v}" for v in VARIANTS for m in MATCHERS]


@pytest.fixture(scope="module")
def shifted_pair():
    rng = np.random.default_rng(0)
    left = rng.integers(0, 256, (64, 160, 3), dtype=np.uint8)
    left = np.repeat(np.repeat(left[::2, ::2], 2, 0), 2, 1)  # 2x2 blobs: matchable texture
    right = np.roll(left, -7, axis=1)  # left(x) = right(x - 7): disparity 7 everywhere
    return left, right


def with_baselines(**sections) -> BaselinesConfig:
    """Default baselines with some sections' fields replaced: ``sobel={"ksize": 5}``."""
    cfg = BaselinesConfig()
    for name, fields in sections.items():
        cfg = dataclasses.replace(cfg, **{name: dataclasses.replace(getattr(cfg, name), **fields)})
    return cfg


# ------------------------------------------------------------------------------ registry
def test_every_variant_is_registered_on_both_matchers():
    assert len(VARIANT_METHODS) == 8
    for name in VARIANT_METHODS:
        assert name in CLASSICAL_METHODS, name
    assert {"bm", "sgbm", "census"} <= set(CLASSICAL_METHODS.names())


@pytest.mark.parametrize("method", VARIANT_METHODS)
def test_each_variant_recovers_a_constant_shift(method, shifted_pair):
    left, right = shifted_pair
    disp = run_classical(method, left, right, BaselinesConfig(), max_disp=32)
    assert disp.shape == left.shape[:2] and disp.dtype == np.float32
    inner = disp[8:-8, 48:-16]  # BM/SGBM leave the first num_disparities columns empty
    valid = inner > 0
    assert valid.mean() > 0.8
    assert np.median(inner[valid]) == pytest.approx(7.0, abs=0.1)
    assert (disp >= 0).all()


# ------------------------------------------------------------------------ image inputs
def test_overlay_colours_each_edge_against_its_neighbourhood():
    grey = np.array([0, 0, 0, 200, 200, 200], np.uint8)
    image = np.repeat(np.repeat(grey[None, :, None], 3, 0), 3, 2)  # 3 equal rows, RGB
    edges = np.zeros((3, 6), np.uint8)
    edges[:, 2:4] = 255
    # window 1: each pixel's own grey: column 2 (0) is dark -> white, column 3 (200) -> black
    out = overlay_edges(image, edges, brightness_window=1, brightness_threshold=128)
    assert (out[:, 2] == 255).all() and (out[:, 3] == 0).all()
    assert (out[:, [0, 1, 4, 5]] == image[:, [0, 1, 4, 5]]).all()  # off the edges: unchanged
    # window 3: column 2 sees (0 + 0 + 200) / 3 = 66.7 -> white; column 3 sees 133.3 -> black
    out = overlay_edges(image, edges, brightness_window=3, brightness_threshold=128)
    assert (out[:, 2] == 255).all() and (out[:, 3] == 0).all()
    # window 5: column 3 sees (0 + 0 + 200 + 200 + 200) / 5 = 120 < 128 -> white now
    out = overlay_edges(image, edges, brightness_window=5, brightness_threshold=128)
    assert (out[:, 3] == 255).all()


def test_sobel_step_gain_and_magnitude_by_hand():
    # aperture 3: taps [-1, 0, 1] x smoothing [1, 2, 1] -> 1 * 4; aperture 5: (1 + 2) * 16
    assert sobel_step_gain(3) == 4.0 and sobel_step_gain(5) == 48.0 and sobel_step_gain(1) == 1.0
    grey = np.zeros((5, 8), np.uint8)
    grey[:, 4:] = 100  # a vertical step of 100 between columns 3 and 4
    mag = sobel_magnitude(grey, SobelConfig(ksize=3, gain=1.0))
    assert mag.dtype == np.uint8
    np.testing.assert_array_equal(mag[2], [0, 0, 0, 100, 100, 0, 0, 0])
    assert sobel_magnitude(grey, SobelConfig(ksize=3, gain=2.0))[2, 3] == 200
    assert sobel_magnitude(grey, SobelConfig(ksize=3, gain=3.0))[2, 3] == 255  # clipped
    assert sobel_magnitude(grey, SobelConfig(ksize=5, gain=1.0))[2].max() == 100


def test_bm_on_a_grey_map_through_equal_rgb_channels_is_exact():
    # the variants hand BM a one-channel map as three equal channels; the bm method's
    # RGB -> grey conversion must give the map back unchanged, for every 8-bit value
    values = np.arange(256, dtype=np.uint8)[None, :]
    grey = cv2.cvtColor(np.dstack([values] * 3), cv2.COLOR_RGB2GRAY)
    np.testing.assert_array_equal(grey, values)


# ---------------------------------------------------------------------- coarse to fine
def test_fine_offsets_search_order():
    assert fine_offsets(0) == [0]
    assert fine_offsets(2) == [0, -1, 1, -2, 2]


@pytest.mark.parametrize(
    "delta, block, weights",
    [(2, 3, (1.0, 1.0, 1.0)), (3, 5, (1.0, 0.0, 2.0)), (1, 1, (0.5, 2.0, 1.0)), (0, 3, (1, 1, 1))],
)
def test_coarse_to_fine_matches_its_slow_reference(delta, block, weights):
    rng = np.random.default_rng(1)
    h, w = 12, 26
    scene = rng.integers(0, 256, (h, w + 8, 3), dtype=np.uint8)
    left, right = scene[:, :w].copy(), scene[:, 4 : 4 + w].copy()  # true disparity 4
    # coarse maps with holes, sub-pixel values, values near 0 and pointing off the image
    d0 = rng.choice([0.0, 0.5, 2.5, 3.0, 3.3125, 4.0, 5.0, 6.75, 25.0], size=(h, w))
    d0 = d0.astype(np.float32)
    lf = hybrid_features(left, census_window=5, sobel_ksize=3)
    rf = hybrid_features(right, census_window=5, sobel_ksize=3)
    kw = {"delta": delta, "block_size": block, "weights": weights}
    fast = refine_coarse_to_fine(lf, rf, d0, **kw)
    slow = refine_coarse_to_fine_reference(lf, rf, d0, **kw)
    assert fast.dtype == np.float32 and fast.shape == (h, w)
    np.testing.assert_allclose(fast, slow, rtol=0, atol=1e-6)
    assert (fast[d0 == 0] == 0).all()
    if delta:
        assert (fast != d0).mean() > 0.2  # the refinement did move many pixels


def test_coarse_to_fine_corrects_a_coarse_map_off_by_one_and_keeps_sub_pixels(shifted_pair):
    left, right = shifted_pair
    lf = hybrid_features(left, census_window=5, sobel_ksize=3)
    rf = hybrid_features(right, census_window=5, sobel_ksize=3)
    d0 = np.full(left.shape[:2], 6.0, np.float32)  # the truth is 7
    d0[:, :20] = 0.0  # no coarse value: stays none
    out = refine_coarse_to_fine(lf, rf, d0, delta=2, block_size=5)
    assert (out[:, :20] == 0).all()
    assert (out[4:-4, 24:-4] == 7.0).all()
    # a quarter pixel off: the whole-pixel steps 6.25 -> 7.25 are the best it can do
    out = refine_coarse_to_fine(lf, rf, np.full_like(d0, 6.25), delta=2, block_size=5)
    assert (out[4:-4, 24:-4] == 7.25).all()


def test_coarse_to_fine_keeps_d0_where_every_offset_costs_the_same():
    flat = np.full((10, 30, 3), 90, np.uint8)  # no texture: every offset ties
    f = hybrid_features(flat, census_window=5, sobel_ksize=3)
    d0 = np.full((10, 30), 5.5, np.float32)
    out = refine_coarse_to_fine(f, f, d0, delta=2, block_size=3)
    # from x = 9 every block member sees the right view at every offset (x - 1 - 7.5 >= 0)
    np.testing.assert_array_equal(out[:, 9:], d0[:, 9:])
    # at x = 3 only offset -2 puts any block member (x = 4, at 4 - 3.5) inside the right view
    assert (out[:, 3] == 3.5).all()


@pytest.mark.parametrize(
    "section, fields, key",
    [
        ("coarse_to_fine", {"block_size": 4}, "baselines.coarse_to_fine.block_size"),
        ("coarse_to_fine", {"delta": -1}, "baselines.coarse_to_fine.delta"),
        ("coarse_to_fine", {"weight_census": -1.0}, "weight_census"),
        ("coarse_to_fine", {"census_window": 4}, "baselines.coarse_to_fine.census_window"),
        ("sobel", {"ksize": 4}, "baselines.sobel.ksize"),
        ("canny", {"low_threshold": 200.0}, "baselines.canny.low_threshold"),
        ("canny_overlay", {"aperture_size": 9}, "baselines.canny_overlay.aperture_size"),
        ("canny_overlay", {"brightness_window": 4}, "baselines.canny_overlay.brightness_window"),
    ],
)
def test_bad_variant_settings_name_their_key(section, fields, key, shifted_pair):
    method = {"coarse_to_fine": "sgbm_coarse_to_fine", "sobel": "bm_sobel"}.get(
        section, f"sgbm_{section}"
    )
    with pytest.raises(ConfigError, match=key.replace(".", r"\.")):
        run_classical(method, *shifted_pair, with_baselines(**{section: fields}), 32)


# ------------------------------------------------------------------- narrow images
def test_clamp_num_disparities_by_hand():
    assert clamp_num_disparities(1242, 192, 5, matcher="sgbm_3way") == 192
    assert clamp_num_disparities(1242, 100, 5) == 112  # rounded up to a multiple of 16
    # 3-way SGBM needs width >= n + 1: 99 columns leave 96 disparities
    assert clamp_num_disparities(100, 192, 5, matcher="sgbm_3way") == 96
    # 5-path SGBM needs width >= n + b // 2 + 1: 100 - 3 = 97 -> 96; b = 11: 100 - 6 -> 80
    assert clamp_num_disparities(100, 192, 5, matcher="sgbm") == 96
    assert clamp_num_disparities(100, 192, 11, matcher="sgbm") == 80
    # BM needs width >= n + b - 1: 20 columns with b = 5 fit exactly 16, 19 do not
    assert clamp_num_disparities(20, 192, 5) == 16
    with pytest.raises(DataError, match=r"19 px wide .* at least 20; lower baselines\.bm\.block"):
        clamp_num_disparities(19, 192, 5)
    with pytest.raises(DataError, match=r"baselines\.sobel\.block_size"):
        clamp_num_disparities(10, 16, 3, matcher="hh", key="baselines.sobel")


PROBE = textwrap.dedent(
    """
    import json, os, sys
    import cv2, numpy as np
    MODES = {"sgbm": cv2.STEREO_SGBM_MODE_SGBM, "hh": cv2.STEREO_SGBM_MODE_HH,
             "sgbm_3way": cv2.STEREO_SGBM_MODE_SGBM_3WAY}

    def works(matcher, width, n, b):
        rng = np.random.default_rng(0)
        scene = rng.integers(0, 256, (24, width + 3, 3), dtype=np.uint8)
        left, right = scene[:, :width].copy(), scene[:, 3:].copy()
        if matcher == "bm":
            m = cv2.StereoBM_create(numDisparities=n, blockSize=b)
            left, right = left[..., 0].copy(), right[..., 0].copy()
        else:
            m = cv2.StereoSGBM_create(minDisparity=0, numDisparities=n, blockSize=b,
                                      mode=MODES[matcher])
        try:
            d = m.compute(left, right)
        except cv2.error:
            return False
        sane = ((d == -16) | ((d >= 0) & (d <= 16 * n))).all()  # BM may return garbage
        return bool(sane and (d >= 0).any())

    out = []
    for matcher, width, n, b in json.loads(sys.argv[1]):
        pid = os.fork()
        if pid == 0:
            os._exit(0 if works(matcher, width, n, b) else 1)
        _, status = os.waitpid(pid, 0)  # a crash counts as not working
        out.append(os.WIFEXITED(status) and os.WEXITSTATUS(status) == 0)
    print(json.dumps(out))
    """
)


def test_min_width_is_the_exact_opencv_boundary():
    cases = [(m, n, b) for m, b in [("bm", 5), ("bm", 15), ("sgbm", 5), ("sgbm", 11), ("hh", 3),
             ("sgbm_3way", 5), ("sgbm_3way", 11)] for n in (16, 48)]  # fmt: skip
    probes = []
    for matcher, n, b in cases:
        w = min_width(n, b, matcher)
        probes += [(matcher, w, n, b), (matcher, w - 1, n, b)]
    result = subprocess.run(
        [sys.executable, "-c", PROBE, json.dumps(probes)],
        capture_output=True,
        text=True,
        check=True,
    )
    works = json.loads(result.stdout)
    for (matcher, w, n, b), ok in zip(probes, works):
        expected = w == min_width(n, b, matcher)
        assert ok == expected, (matcher, "width", w, "disparities", n, "block", b)


@pytest.mark.parametrize("method", ["sgbm", "bm", "census", *VARIANT_METHODS])
def test_every_method_runs_on_an_image_narrower_than_the_range(method):
    rng = np.random.default_rng(2)
    scene = rng.integers(0, 256, (24, 52, 3), dtype=np.uint8)
    left, right = scene[:, :48].copy(), scene[:, 4:].copy()  # 48 px wide, 192 disparities
    # BM clamped to 32 disparities keeps a strip 3 columns wide; its speckle filter (100 px
    # regions by default) would remove all of it
    cfg = with_baselines(bm={"speckle_window_size": 0})
    disp = run_classical(method, left, right, cfg, max_disp=192)
    assert disp.shape == (24, 48) and (disp >= 0).all() and (disp > 0).any()
    assert disp.max() <= 48  # no garbage from beyond the range


def test_too_narrow_or_too_short_images_are_one_line_errors():
    rng = np.random.default_rng(3)
    narrow = rng.integers(0, 256, (24, 18, 3), dtype=np.uint8)
    with pytest.raises(DataError, match=r"18 px wide.*baselines\.bm\.block_size"):
        run_classical("bm", narrow, narrow, BaselinesConfig(), 192)
    narrower = narrow[:, :16].copy()  # 3-way SGBM needs 16 + 1 columns
    with pytest.raises(DataError, match=r"16 px wide.*sgbm\.block_size"):
        run_classical("sgbm_sobel", narrower, narrower, BaselinesConfig(), 192)
    short = rng.integers(0, 256, (12, 64, 3), dtype=np.uint8)  # BM's block is 15
    with pytest.raises(DataError, match=r"12 px high.*baselines\.bm\.block_size"):
        run_classical("bm_canny", short, short, BaselinesConfig(), 32)


# --------------------------------------------------------------------------- end to end
def test_eval_method_variant_writes_the_report_columns(tmp_path, capsys):
    root = make_kitti2015(tmp_path / "kitti2015", ids=(3, 4), widths=(48, 40), testing=())
    out = tmp_path / "out"
    rc = main(["eval", "--method", "sgbm_coarse_to_fine", "--dataset", "kitti2015",
               "--data-root", str(root), "--split", "all", "--out", str(out)])  # fmt: skip
    assert rc == 0
    m = json.loads((out / "metrics.json").read_text())
    assert m["num_images"] == 2 and m["source"]["method"] == "sgbm_coarse_to_fine"
    for block in m["disparity_by_reduction"].values():
        assert block["mae"] == block["epe"] and block["epe"] > 0
        assert block["rmse"] ** 2 == pytest.approx(block["mae"] ** 2 + block["sd"] ** 2)
        assert block["sad"] > 0 and block["ssd"] > 0 and "bad3" in block and "bad5" in block
    rc = main(["eval", "--method", "sgbm_sobl", "--dataset", "kitti2015", "--data-root",
               str(root), "--split", "all", "--out", str(tmp_path / "x")])  # fmt: skip
    assert rc == 2
    err = capsys.readouterr().err
    assert "unknown --method 'sgbm_sobl'" in err and "sgbm_sobel" in err
