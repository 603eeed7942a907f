"""semstereo demo end to end, at a tiny scale (the real run is about 10 minutes)."""

from __future__ import annotations

import json
import re

import cv2
import numpy as np
import pytest

import semstereo.data.datasets  # noqa: F401  (fills the registry)
from semstereo.cli import main
from semstereo.engine.demo import class_comparison, demo_goals, preview_indices
from semstereo.engine.demo_preview import COLUMNS, GAP, LEGEND_HEIGHT
from semstereo.registry import DATASETS


def test_demo_runs_end_to_end(tmp_path, capsys):
    data, out = tmp_path / "synthetic", tmp_path / "demo"
    tiny = [
        "data.synthetic.scenes=2",
        "data.synthetic.frames_per_scene=2",
        "data.synthetic.size=[64,192]",
        "data.synthetic.variations=[clone]",
        "data.train.0.variations=[clone]",
        "data.val.0.variations=[clone]",
        "data.augment.crop_size=[64,128]",
        "data.num_workers=0",
        "model.width=0.125",
        "model.semantic.channels=16",
        "train.log_every=1",
    ]
    rc = main(
        ["demo", "--steps", "2", "--minutes", "5", "--data", str(data), "--out", str(out), *tiny]
    )
    assert rc == 0
    summary = json.loads((out / "demo_summary.json").read_text())
    assert set(summary) == {"model", "sgbm", "constant"}
    for name, metrics in summary.items():
        assert metrics["num_images"] == 2, name
        assert metrics["disparity"]["epe"] > 0
    assert summary["model"]["semantic"]["miou"] >= 0 and summary["model"]["per_class"]
    # the constant baseline predicts the median training disparity everywhere: its EPE is the
    # image-averaged mean |gt - c| over valid pixels, worked out here from the files
    assert summary["constant"]["disparity"]["density"] == 100.0
    c = summary["constant"]["constant_disparity"]
    val = DATASETS.get("vkitti2")(data, split="val", variations=["clone"])
    per_image = []
    for i in range(len(val)):
        raw = val.load_raw(i)
        gt = raw["disp"][raw["disp_valid"]]
        per_image.append(np.abs(gt - c).mean())
    assert summary["constant"]["disparity"]["epe"] == pytest.approx(np.mean(per_image), rel=1e-5)
    captured = capsys.readouterr()
    printed = captured.out
    for word in ("model", "sgbm", "constant", "per-class", "tensorboard --logdir", "parameters",
                 "GFLOPs per 64x192 frame", "EPE model", "EPE SGBM", "lower EPE"):  # fmt: skip
        assert word in printed
    # the closing lines name the picture and which goals the model meets or misses
    assert f"picture: {out / 'demo_preview.png'}" in printed
    assert re.search(r"the model (beats|does not beat) SGBM on", printed)
    # not a terminal (pytest captures both streams): no progress bar, whose carriage-return
    # updates would fill a log file, but one plain line per log_every steps with the progress
    assert "\r" not in captured.err and "\r" not in captured.out
    assert re.search(r"INFO step 1/2 \(50 %\) epoch \d+ .*min left\)\n", captured.err)
    assert re.search(r"INFO step 2/2 \(100 %\) epoch ", captured.err)
    assert (out / "checkpoints" / "step_0000002.pt").is_file()
    assert (data / "semstereo_synthetic.json").is_file()  # generated on first use
    # the picture: two rows of four 64x192 tiles for each of the two held-out frames
    preview = cv2.imread(str(out / "demo_preview.png"))
    assert preview.shape == (2 * 2 * (64 + GAP) + LEGEND_HEIGHT, COLUMNS * (192 + GAP) - GAP, 3)


def test_demo_budget_scales_the_step_milestones():
    from semstereo.config import load_config
    from semstereo.engine.demo import default_config_path, with_budget
    from semstereo.errors import CommandError

    cfg = load_config(default_config_path())
    t = cfg.train
    assert t.max_steps > 0 and t.schedule.unit == "step" and t.max_minutes > 0
    short = with_budget(cfg, steps=t.max_steps // 2, minutes=3)
    assert short.train.max_steps == t.max_steps // 2 and short.train.max_minutes == 3
    ratio = [m / t.max_steps for m in t.schedule.milestones]
    got = [m / short.train.max_steps for m in short.train.schedule.milestones]
    assert got == pytest.approx(ratio, abs=0.01)
    assert with_budget(cfg, None, None) == cfg
    with pytest.raises(CommandError, match="--steps"):
        with_budget(cfg, steps=0, minutes=None)
    with pytest.raises(CommandError, match="--minutes"):
        with_budget(cfg, steps=None, minutes=-1)


def metrics(epe: float, d1: float, per_class: dict[str, tuple[int, float, float]]) -> dict:
    return {
        "disparity": {"epe": epe, "d1": d1},
        "per_class": {c: {"pixels": n, "epe": e, "d1": d} for c, (n, e, d) in per_class.items()},
    }


def test_class_comparison_and_goals_side_by_side():
    model = metrics(0.6, 3.0, {"Road": (600, 0.3, 1.0), "Pole": (100, 2.0, 9.0),
                               "TrafficSign": (50, 0.5, 2.0), "Sky": (0, 0.0, 0.0)})  # fmt: skip
    sgbm = metrics(0.7, 4.0, {"Road": (600, 0.4, 2.0), "Pole": (100, 1.0, 5.0),
                              "TrafficSign": (50, 0.7, 1.0), "Truck": (250, 1.0, 1.0)})  # fmt: skip
    rows = class_comparison(model, sgbm)
    # classes both score (Sky has no pixel, Truck only SGBM's block), the most frequent first
    assert [r.name for r in rows] == ["Road", "Pole", "TrafficSign"]
    assert [r.share for r in rows] == pytest.approx([80.0, 100 / 7.5, 50 / 7.5])
    assert (rows[1].model_epe, rows[1].sgbm_epe, rows[1].model_d1, rows[1].sgbm_d1) == (
        2.0, 1.0, 9.0, 5.0)  # fmt: skip
    assert [r.model_better for r in rows] == [True, False, True]
    goals = demo_goals(model, sgbm)
    assert goals == [("EPE", True), ("D1", True), ("Pole EPE", False), ("TrafficSign EPE", True)]
    worse = metrics(0.8, 3.0, {"Road": (600, 0.3, 1.0)})
    assert demo_goals(worse, sgbm) == [("EPE", False), ("D1", True)]


def test_preview_frames_spread_over_the_held_out_set():
    assert preview_indices(40, 3) == [0, 20, 39]
    assert preview_indices(40, 1) == [0]
    assert preview_indices(2, 3) == [0, 1]
    assert preview_indices(40, 0) == [] and preview_indices(0, 3) == []
