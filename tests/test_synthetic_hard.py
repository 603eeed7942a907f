"""The harder variant of the synthetic data (``data.synthetic.hard``): each knob changes the
rendered images in the documented way and nothing else, and the defaults leave the generator
byte for byte as it was.

Tiny sizes (32 x 96 to 48 x 160, a frame or two): the module takes a few seconds.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np
import pytest

from semstereo.config import HardSynthConfig, SynthConfig, load_config
from semstereo.data.synthetic import BASELINE, Intrinsics, ensure_synthetic, generate_dataset
from semstereo.data.synthetic import materials as M
from semstereo.data.synthetic.camera import camera_pose, stereo_extrinsics, variation_yaw
from semstereo.data.synthetic.hard import Hardness
from semstereo.data.synthetic.layout import CLASS, build_scene
from semstereo.data.synthetic.noise import hash_cells
from semstereo.data.synthetic.primitives import BOX, PrimBuilder
from semstereo.data.synthetic.render import render_view
from semstereo.data.synthetic.writer import read_manifest
from semstereo.errors import ConfigError

H, W = 48, 160
SEED = 7
VEHICLES = [CLASS["Car"], CLASS["Van"], CLASS["Truck"]]

# sha256 of the rendered arrays (rgb uint8, depth float32, labels uint8, in that order) of both
# cameras of frames 0-1 of scenes 0-1, seed 3, 32 x 96, clone: computed with the generator as it
# was before the harder variant existed. The arrays, not the JPEG / PNG files, so the pin does
# not depend on the image codecs' versions.
DEFAULT_RENDER_SHA256 = "ac1221923139b5c4cdfc5e92fafc6fe45604d96060424e4c130bbb2e515a93a3"


def rig(scene, frame: int, variation: str = "clone"):
    e0, e1 = stereo_extrinsics(scene.camera0_centre(frame), variation_yaw(variation))
    return e0, e1, 0.5 * (camera_pose(e0)[1] + camera_pose(e1)[1])


PLAIN = Hardness()


def left_view(hard: Hardness = PLAIN, scene_index: int = 1, sensor=(None, None)):
    scene = build_scene(SEED, scene_index, "Scene", 2)
    intr = Intrinsics.for_size(H, W)
    e0, _, mid = rig(scene, 1)
    return render_view(scene, 1, e0, intr, mid, hard=hard, sensor=sensor)


def tree_files(root: Path) -> dict[str, bytes]:
    return {
        str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()
    }


# ------------------------------------------------------------------------- defaults


def test_default_render_is_byte_identical_to_the_generator_before_the_variant():
    digest = hashlib.sha256()
    intr = Intrinsics.for_size(32, 96)
    for index in range(2):
        scene = build_scene(3, index, "S", 2)
        for frame in range(2):
            e0, e1, mid = rig(scene, frame)
            for world_to_cam in (e0, e1):
                view = render_view(scene, frame, world_to_cam, intr, mid)
                for a in (view.rgb, view.depth, view.labels):
                    digest.update(np.ascontiguousarray(a).tobytes())
    assert digest.hexdigest() == DEFAULT_RENDER_SHA256


def test_zero_knobs_write_the_default_tree_and_manifest(tmp_path):
    kw = dict(scenes=1, frames_per_scene=1, size=(32, 96), seed=3, variations=["clone"])
    plain = generate_dataset(tmp_path / "plain", workers=1, **kw)
    zeros = {k: 0.0 for k in ("low_texture", "reflective", "illumination", "noise", "repeated")}
    explicit = generate_dataset(tmp_path / "zeros", workers=1, hard=zeros, **kw)
    assert tree_files(plain) == tree_files(explicit)
    assert "hard" not in read_manifest(plain)["params"]
    # the config's defaults are the same zeros, and ensure_synthetic reuses the plain tree
    assert HardSynthConfig() == HardSynthConfig(**zeros)
    cfg = SynthConfig(scenes=1, frames_per_scene=1, size=[32, 96], seed=3, variations=["clone"])
    before = {p: p.stat().st_mtime_ns for p in plain.rglob("*") if p.is_file()}
    ensure_synthetic(plain, cfg)
    assert {p: p.stat().st_mtime_ns for p in plain.rglob("*") if p.is_file()} == before


# ----------------------------------------------------------------------- each knob


def local_std(grey: np.ndarray) -> np.ndarray:
    """Standard deviation of each pixel's 3 x 3 neighbourhood (edges: the valid part)."""
    pad = np.pad(grey, 1, mode="edge")
    stack = np.stack(
        [pad[i : i + grey.shape[0], j : j + grey.shape[1]] for i in range(3) for j in range(3)]
    )
    return stack.std(axis=0)


def test_low_texture_pulls_every_surface_towards_its_flat_colour():
    full, half, flat = (left_view(Hardness(low_texture=k)) for k in (0.0, 0.5, 1.0))
    for view in (half, flat):  # geometry and labels untouched
        np.testing.assert_array_equal(view.depth, full.depth)
        np.testing.assert_array_equal(view.labels, full.labels)
    ground = np.isin(full.labels, [CLASS["Road"], CLASS["Terrain"]])
    solid = full.labels != CLASS["Sky"]
    # k = 0.5 lies halfway between the textured and the flat image (8-bit rounding: 1 level)
    a, b, c = (v.rgb.astype(np.float32) for v in (full, half, flat))
    off = np.abs(b - (a + c) / 2).max(axis=2)
    assert (off[solid] <= 1.0).mean() > 0.99
    np.testing.assert_array_equal(half.rgb[~solid], full.rgb[~solid])  # the sky is left alone
    # the ground's fine texture: half the local contrast at k = 0.5, almost none at k = 1
    grey = {
        k: v.rgb.astype(np.float32).mean(axis=2)
        for k, v in (("full", full), ("half", half), ("flat", flat))
    }
    inner = ground & (local_std(ground.astype(np.float32)) == 0)
    contrast = {k: float(np.median(local_std(g)[inner])) for k, g in grey.items()}
    assert contrast["full"] > 1.0, contrast
    assert 0.35 < contrast["half"] / contrast["full"] < 0.65, contrast
    assert contrast["flat"] < 0.25 * contrast["full"], contrast


def test_reflective_mirrors_the_sky_on_vehicles_differently_in_each_view():
    scene = build_scene(SEED, 2, "Scene", 2)
    intr = Intrinsics.for_size(H, W)
    e0, e1, mid = rig(scene, 1)
    plain = render_view(scene, 1, e0, intr, mid)
    vehicle = np.isin(plain.labels, VEHICLES)
    assert vehicle.mean() > 0.05  # the test scene shows vehicles
    mirror = Hardness(reflective=1.0)
    shiny = render_view(scene, 1, e0, intr, mid, hard=mirror)
    change = np.abs(shiny.rgb.astype(int) - plain.rgb.astype(int)).max(axis=2)
    assert (change[vehicle] > 3).mean() > 0.9
    np.testing.assert_array_equal(shiny.rgb[~vehicle], plain.rgb[~vehicle])
    # the right camera through (x - f B / z, y) sees the same point: the same colour without
    # reflections, another with them (each camera mirrors its own ray)
    finite = np.isfinite(plain.depth)
    disp = np.where(finite, intr.f * BASELINE / np.where(finite, plain.depth, 1), 0)
    rays = intr.ray_directions()
    rays[..., 0] -= disp / intr.f
    gaps = {}
    for name, hard in (("plain", Hardness()), ("shiny", mirror)):
        left = render_view(scene, 1, e0, intr, mid, hard=hard)
        right = render_view(scene, 1, e1, intr, mid, rays=rays, cull=False, hard=hard)
        rel = np.abs(right.depth / np.where(finite, plain.depth, 1) - 1)
        same = finite & vehicle & (rel < 1e-4)
        gaps[name] = np.abs(right.rgb.astype(int) - left.rgb.astype(int)).max(axis=2)[same]
    assert gaps["plain"].size > 200
    assert (gaps["plain"] <= 2).mean() > 0.99
    assert (gaps["shiny"] > 2).mean() > 0.5 and gaps["shiny"].mean() > 3.0


def test_illumination_gives_each_view_its_own_gain_and_ramp():
    a = 0.2
    hard = Hardness(illumination=a)
    gains = [hard.sensor(SEED, 0, frame, cam, H, W)[0] for frame in range(4) for cam in (0, 1)]
    lo, hi = (1 - a) * (1 - a / 2), (1 + a) * (1 + a / 2)
    for g in gains:
        assert g.shape == (H, W) and lo <= g.min() and g.max() <= hi
        np.testing.assert_array_equal(g, np.broadcast_to(g[0], (H, W)))  # a horizontal ramp
        ramp = np.diff(g[0].astype(np.float64))
        assert np.allclose(ramp, ramp[0], atol=1e-6)  # linear in x
    # the two cameras of a frame differ, and the draws repeat exactly
    assert all(not np.array_equal(gains[2 * f], gains[2 * f + 1]) for f in range(4))
    np.testing.assert_array_equal(hard.sensor(SEED, 0, 3, 1, H, W)[0], gains[7])
    # in the image: the linear colour times the gain (8-bit rounding: 1 level), unsaturated
    gain = gains[1]
    plain = left_view().rgb.astype(np.float32)
    lit = left_view(sensor=(gain, None)).rgb.astype(np.float32)
    expected = plain * gain[:, :, None]
    ok = expected < 250
    assert ok.mean() > 0.9
    assert (np.abs(lit - expected)[ok] <= 1.0).mean() > 0.99


def test_noise_is_gaussian_independent_between_views_and_reproducible():
    sigma = 4.0
    hard = Hardness(noise=sigma)
    _, n0 = hard.sensor(SEED, 1, 1, 0, H, W)
    _, n1 = hard.sensor(SEED, 1, 1, 1, H, W)
    assert n0.shape == (H, W, 3)
    assert abs(float(n0.std()) - sigma) < 0.2 and abs(float(n0.mean())) < 0.2
    assert abs(float(np.corrcoef(n0.ravel(), n1.ravel())[0, 1])) < 0.05
    np.testing.assert_array_equal(n0, hard.sensor(SEED, 1, 1, 0, H, W)[1])
    plain = left_view().rgb.astype(np.float32)
    noisy = left_view(sensor=(None, n0)).rgb.astype(np.float32)
    inside = (plain > 20) & (plain < 235)  # no clipping
    diff = (noisy - plain)[inside]
    assert abs(float(diff.std()) - sigma) < 0.3 and abs(float(diff.mean())) < 0.2


def wall_patch(seed: int, repeated: float, fp: float = 0.02) -> np.ndarray:
    """Grey albedo (0-255) of a 120 x 120 patch of a plain facade wall (no windows: spacing and
    floor height larger than the box), columns along the wall."""
    builder = PrimBuilder()
    centre = np.array([0.0, -5.0, 20.0])
    builder.add(
        BOX, centre, (5, 5, 5), 0, M.FACADE, (0.7, 0.65, 0.6), seed, params=(100.0, 100.0, 1.0, 1.0)
    )
    table = builder.build()
    u, v = np.meshgrid(np.arange(120) * fp - 1.8, np.arange(120) * fp - 1.8)
    local = np.stack([np.full(u.size, -5.0), v.ravel(), u.ravel()], 1).astype(np.float32)
    normal = np.tile(np.array([-1, 0, 0], np.float32), (u.size, 1))
    surf = M.Surface(
        world=local + centre.astype(np.float32),
        local=local,
        normal_local=normal,
        normal_world=normal,
        fp=np.full(u.size, fp, np.float32),
        prim=np.zeros(u.size, np.int64),
        table=table,
        repeated=repeated,
    )
    return (M.ALBEDO[M.FACADE](surf).mean(axis=1) * 255).reshape(120, 120)


def test_repeated_clads_the_picked_facades_with_periodic_ribs():
    seeds = np.arange(2000, dtype=np.int32)
    # the share of facades picked follows the knob (a hash of the seed, not the layout's RNG)
    for p in (0.25, 0.5):
        assert abs(float((hash_cells(131, seeds) < p).mean()) - p) < 0.04
    seed = int(next(s for s in seeds if hash_cells(131, np.array([s]))[0] < 0.5))
    period = 0.3 + 0.3 * float(hash_cells(137, np.array([seed], np.int32))[0])
    plain, ribbed = wall_patch(seed, 0.0), wall_patch(seed, 1.0)
    ratio = ribbed.mean(axis=0) / plain.mean(axis=0)  # [120] along the wall
    # ribs: 0.6 of the wall's brightness over half of every period, 1.0 between them
    dark = ratio < 0.8
    assert 0.4 < dark.mean() < 0.6, dark.mean()
    assert ratio.min() == pytest.approx(0.6, abs=0.02) and ratio.max() == pytest.approx(1.0)
    # the dark runs repeat every period (in columns of 0.02 m)
    starts = np.flatnonzero(dark[1:] & ~dark[:-1])
    assert len(starts) >= 3
    np.testing.assert_allclose(np.diff(starts) * 0.02, period, atol=0.03)
    # a facade the knob does not pick keeps its wall
    unpicked = int(next(s for s in seeds if hash_cells(131, np.array([s]))[0] > 0.5))
    np.testing.assert_array_equal(wall_patch(unpicked, 0.5), wall_patch(unpicked, 0.0))


def test_hard_tree_keeps_the_ground_truth_and_records_its_knobs(tmp_path):
    kw = dict(scenes=1, frames_per_scene=2, size=(32, 96), seed=3, variations=["clone"])
    plain = generate_dataset(tmp_path / "plain", workers=1, **kw)
    knobs = {
        "low_texture": 0.5,
        "reflective": 0.5,
        "illumination": 0.1,
        "noise": 2.0,
        "repeated": 0.5,
    }
    hard = generate_dataset(tmp_path / "hard", workers=1, hard=knobs, **kw)
    assert read_manifest(hard)["params"]["hard"] == knobs
    a, b = tree_files(plain), tree_files(hard)
    assert a.keys() == b.keys()
    changed = {k for k in a if a[k] != b[k]}
    # only the colour images differ (and the manifest); depth and labels are the same files
    assert changed == {k for k in a if k.endswith(".jpg")} | {"semstereo_synthetic.json"}
    # the config section reaches the generator and a change of knob regenerates the tree
    cfg = SynthConfig(
        **{k: v for k, v in kw.items() if k != "size"}, size=[32, 96], hard=HardSynthConfig(**knobs)
    )
    ensure_synthetic(tmp_path / "plain", cfg)
    assert tree_files(tmp_path / "plain") == b


@pytest.mark.parametrize(
    "knob, value", [("noise", 21.0), ("illumination", 0.6), ("low_texture", -0.1)]
)
def test_out_of_range_knobs_are_errors_naming_the_key(tmp_path, knob, value):
    with pytest.raises(ConfigError, match=f"synthetic hard.{knob}"):
        generate_dataset(
            tmp_path / "x", scenes=1, frames_per_scene=1, size=(32, 96), hard={knob: value}
        )
    with pytest.raises(ConfigError, match=f"data.synthetic.hard.{knob}"):
        load_config(None, [f"data.synthetic.hard.{knob}={value}"])
    with pytest.raises(ConfigError, match="hard.shiny: unknown key"):
        generate_dataset(tmp_path / "x", scenes=1, frames_per_scene=1, hard={"shiny": 1.0})
    assert not (tmp_path / "x").exists()


def test_synth_command_takes_the_knobs(tmp_path, capsys):
    from semstereo.cli import main

    out = tmp_path / "cli"
    argv = [
        "synth",
        "--out",
        str(out),
        "--scenes",
        "1",
        "--frames-per-scene",
        "1",
        "--size",
        "32x96",
        "--variations",
        "clone",
        "--noise",
        "3",
        "--reflective",
        "0.4",
    ]
    assert main(argv) == 0
    params = json.loads((out / "semstereo_synthetic.json").read_text())["params"]
    assert params["hard"] == {"reflective": 0.4, "noise": 3.0}
    assert main(["synth", "--out", str(tmp_path / "bad"), "--illumination", "0.9"]) == 2
    assert "--illumination: expected a number in [0, 0.5]" in capsys.readouterr().err
