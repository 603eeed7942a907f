"""The classical OpenCV baselines recover a known shift; the census bits are hand-worked."""

import numpy as np
import pytest

from semstereo.classical import census_transform, run_classical
from semstereo.config_classical import BaselinesConfig


@pytest.fixture(scope="module")
def shifted_pair():
    rng = np.random.default_rng(0)
    left = rng.integers(0, 256, (64, 160, 3), dtype=np.uint8)
    left = np.repeat(np.repeat(left[::2, ::2], 2, 0), 2, 1)  # 2x2 blobs: matchable texture
    right = np.roll(left, -7, axis=1)  # left(x) = right(x - 7): disparity 7 everywhere
    return left, right


@pytest.mark.parametrize("method", ["sgbm", "bm", "census"])
def test_recovers_a_constant_shift(method, shifted_pair):
    left, right = shifted_pair
    disp = run_classical(method, left, right, BaselinesConfig(), max_disp=32)
    assert disp.shape == left.shape[:2] and disp.dtype == np.float32
    inner = disp[8:-8, 48:-16]  # SGBM/BM leave the first num_disparities columns empty
    valid = inner > 0
    assert valid.mean() > 0.8
    assert np.median(inner[valid]) == pytest.approx(7.0, abs=0.1)
    assert (disp >= 0).all()  # OpenCV's negative "no value" became 0


def test_census_bits_by_hand():
    img = np.array([[1, 2, 3], [4, 5, 6], [7, 8, 9]], np.uint8)
    out = census_transform(img, window=3)
    assert out.shape == (3, 3, 1)
    # centre 5: neighbours 1 2 3 4 | 6 7 8 9 in row-major order; darker ones are bits 0-3
    assert out[1, 1, 0] == 0b00001111
    # corner 1 (borders replicated): neighbours 1 1 1 | 1 2 | 4 4 5 -> none darker
    assert out[0, 0, 0] == 0
    # a 5x5 window packs 24 bits into 3 bytes
    assert census_transform(np.zeros((4, 4), np.uint8), 5).shape == (4, 4, 3)


def test_unknown_method_lists_the_valid_ones(shifted_pair):
    with pytest.raises(KeyError, match="valid names: bm, .*census, sgbm"):
        run_classical("sad", *shifted_pair, BaselinesConfig(), 32)
