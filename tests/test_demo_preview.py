"""demo_preview.png: the layout of the picture, the per-frame scores it names, the legend."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from semstereo.data.labels import get_label_set
from semstereo.engine.demo_preview import (
    COLUMNS,
    GAP,
    LEGEND_HEIGHT,
    PreviewFrame,
    frame_scores,
    render_preview,
    write_preview,
)
from semstereo.visualize import (
    disparity_to_color,
    error_legend,
    error_to_color,
    labels_to_color,
)

H, W = 48, 160
BELOW_LABEL = 24  # rows under the text strip of a tile: untouched by the label


def make_frame(seed: int) -> PreviewFrame:
    rng = np.random.default_rng(seed)
    gt = rng.uniform(2, 40, (H, W)).astype(np.float32)
    valid = rng.random((H, W)) > 0.2
    return PreviewFrame(
        sample_id=f"frame{seed}",
        left=rng.integers(0, 256, (H, W, 3), dtype=np.uint8),
        gt=np.where(valid, gt, 0).astype(np.float32),
        valid=valid,
        model=(gt + rng.normal(0, 1, (H, W))).astype(np.float32),
        sgbm=(gt + rng.normal(0, 3, (H, W))).astype(np.float32),
        sem_pred=rng.integers(0, 14, (H, W)).astype(np.uint8),
        sem_true=rng.integers(0, 14, (H, W)).astype(np.uint8),
    )


def tile_at(image: np.ndarray, row: int, col: int) -> np.ndarray:
    y, x = row * (H + GAP), col * (W + GAP)
    return image[y : y + H, x : x + W]


def test_preview_lays_out_two_rows_of_four_tiles_per_frame_and_a_legend():
    palette = get_label_set("vkitti2").palette()
    frames = [make_frame(1), make_frame(2)]
    image = render_preview(frames, max_disp=48, palette=palette)
    assert image.dtype == np.uint8
    assert image.shape == (2 * 2 * (H + GAP) + LEGEND_HEIGHT, COLUMNS * (W + GAP) - GAP, 3)
    for i, f in enumerate(frames):
        expected = [
            [f.left, disparity_to_color(f.gt, 48, f.valid), disparity_to_color(f.model, 48),
             disparity_to_color(f.sgbm, 48)],
            [labels_to_color(f.sem_true, palette), labels_to_color(f.sem_pred, palette),
             error_to_color(f.model, f.gt, f.valid), error_to_color(f.sgbm, f.gt, f.valid)],
        ]  # fmt: skip
        for r in range(2):
            for c in range(COLUMNS):
                got = tile_at(image, 2 * i + r, c)
                np.testing.assert_array_equal(got[BELOW_LABEL:], expected[r][c][BELOW_LABEL:])
                # the label darkens the tile's top-left corner and writes white text on it
                assert (got[:BELOW_LABEL] != expected[r][c][:BELOW_LABEL]).any()
    # white gaps between the tiles, the legend at the bottom
    frames_part = image[:-LEGEND_HEIGHT]
    assert (frames_part[H : H + GAP] == 255).all() and (frames_part[:, W : W + GAP] == 255).all()
    np.testing.assert_array_equal(image[-LEGEND_HEIGHT:], error_legend(image.shape[1]))


def test_preview_refuses_frames_of_different_sizes():
    small = make_frame(3)
    other = PreviewFrame(**{**small.__dict__, "sample_id": "odd", "left": small.left[:, :-2],
                            "gt": small.gt[:, :-2]})  # fmt: skip
    with pytest.raises(ValueError, match="odd"):
        render_preview([small, other], max_disp=48, palette=get_label_set("vkitti2").palette())
    with pytest.raises(ValueError, match="at least one"):
        render_preview([], max_disp=48, palette=get_label_set("vkitti2").palette())


def test_frame_scores_are_the_evaluators_epe_and_d1():
    gt = np.full((4, 4), 10.0, np.float32)
    valid = np.ones((4, 4), bool)
    pred = gt.copy()
    pred[0] += 4.0  # 4 of 16 pixels off by 4 px: > 3 px and > 5 % of 10 px
    pred[1] += 0.5  # 4 pixels off by 0.5 px
    epe, d1 = frame_scores(pred, gt, valid)
    assert epe == pytest.approx((4 * 4.0 + 4 * 0.5) / 16)
    assert d1 == pytest.approx(25.0)
    valid[0] = False  # the gross errors no longer count
    epe, d1 = frame_scores(pred, gt, valid)
    assert epe == pytest.approx(4 * 0.5 / 12) and d1 == 0.0
    assert np.isnan(frame_scores(pred, gt, np.zeros((4, 4), bool))[0])


def test_error_legend_shows_every_kitti_error_colour_in_order():
    strip = error_legend(900)
    assert strip.shape == (22, 900, 3)
    mid = strip[11]  # the row through the colour boxes
    # one pixel per bin: errors of 0.03 .. 20 times the D1 threshold, 5 px at 100 px
    ratios = np.array([[0.03, 0.09, 0.2, 0.4, 0.8, 1.5, 3, 6, 12, 20]], np.float32)
    gt = np.full((1, 10), 100.0, np.float32)
    colours = error_to_color(gt + 5 * ratios, gt, np.ones((1, 10), bool))[0]
    assert len({tuple(c) for c in colours}) == 10
    first = [int(np.flatnonzero((mid == c).all(axis=1))[0]) for c in colours]
    assert first == sorted(first) and len(set(first)) == 10  # every bin, left to right


def test_write_preview_round_trips_through_png(tmp_path):
    palette = get_label_set("vkitti2").palette()
    frames = [make_frame(4)]
    path = write_preview(tmp_path / "demo_preview.png", frames, max_disp=48, palette=palette)
    back = cv2.cvtColor(cv2.imread(str(path)), cv2.COLOR_BGR2RGB)
    np.testing.assert_array_equal(back, render_preview(frames, max_disp=48, palette=palette))
