"""Write synthetic scenes as a Virtual KITTI 2 tree; reuse or regenerate it safely.

Layout written (exactly Virtual KITTI 2's, with all its parts merged under one root)::

    <root>/SceneXX/<variation>/frames/rgb/Camera_{0,1}/rgb_%05d.jpg
    <root>/SceneXX/<variation>/frames/depth/Camera_{0,1}/depth_%05d.png
    <root>/SceneXX/<variation>/frames/classSegmentation/Camera_{0,1}/classgt_%05d.png
    <root>/SceneXX/<variation>/{intrinsic,extrinsic,colors}.txt
    <root>/semstereo_synthetic.json       (this generator's manifest, written last)

A tree is generated in a hidden sibling folder and renamed into place once complete, so a
killed run never leaves a tree that looks complete; the manifest records the parameters and
file counts, so a tree made with other parameters, or one with files missing, is regenerated
rather than read. A folder that holds anything else is never overwritten.
"""

from __future__ import annotations

import json
import logging
import os
import re
import secrets
import shutil
import time
from collections.abc import Mapping, Sequence
from concurrent.futures import ProcessPoolExecutor
from multiprocessing import get_context
from pathlib import Path

import numpy as np

from semstereo.config import HardSynthConfig, SynthConfig
from semstereo.data.io import (
    encode_vkitti_classes,
    write_image,
    write_vkitti_colors,
    write_vkitti_depth,
    write_vkitti_extrinsics,
    write_vkitti_intrinsics,
)
from semstereo.data.labels import VKITTI2_CLASSES, VKITTI2_UNDEFINED
from semstereo.data.synthetic.camera import (
    BASELINE,
    SUPPORTED_VARIATIONS,
    Intrinsics,
    camera_pose,
    stereo_extrinsics,
    variation_yaw,
)
from semstereo.data.synthetic import hard as H
from semstereo.data.synthetic.layout import build_scene
from semstereo.data.synthetic.render import render_view
from semstereo.errors import ConfigError, DataError
from semstereo.osutil import process_alive, usable_cpus, write_json

log = logging.getLogger(__name__)

MANIFEST_NAME = "semstereo_synthetic.json"
GENERATOR = "semstereo.data.synthetic"
# bump when the same parameters would produce different files, so old trees are regenerated
GENERATOR_VERSION = 1
JPEG_QUALITY = 95
MIN_SIZE = 16  # pixels, either side
_PARALLEL_MIN_PIXELS = 2_000_000  # below this many frame pixels, render in-process
# Virtual KITTI 2's scene names first (the SGNet split validates on Scene02), then onwards
_VKITTI2_SCENES = ("Scene01", "Scene02", "Scene06", "Scene18", "Scene20")
MAX_SCENES = len(_VKITTI2_SCENES) + 79  # up to Scene99
COLORS = [*VKITTI2_CLASSES, VKITTI2_UNDEFINED]

_FRAME_DIRS = (
    ("rgb", "rgb_{:05d}.jpg"),
    ("depth", "depth_{:05d}.png"),
    ("classSegmentation", "classgt_{:05d}.png"),
)
_TEXT_FILES = ("intrinsic.txt", "extrinsic.txt", "colors.txt")


def scene_names(count: int) -> list[str]:
    """Scene01, Scene02, Scene06, Scene18, Scene20, then Scene21, Scene22, ..."""
    names = list(_VKITTI2_SCENES[:count])
    names += [f"Scene{21 + i:02d}" for i in range(max(0, count - len(_VKITTI2_SCENES)))]
    return names


class SynthParamError(ConfigError):
    """A generation parameter is out of range; ``key`` names it (``scenes``, ``size``, ...)."""

    def __init__(self, key: str, message: str) -> None:
        super().__init__(f"synthetic {key}: {message}")
        self.key = key
        self.detail = message


def _is_int(v: object) -> bool:
    return isinstance(v, (int, np.integer)) and not isinstance(v, bool)


def _params(
    scenes: int,
    frames_per_scene: int,
    size: Sequence[int],
    seed: int,
    variations: Sequence[str],
    hard: Mapping[str, float] | None = None,
) -> dict:
    """Validated generation parameters, as stored in the manifest. ``hard``: the harder
    variant's knobs (:mod:`.hard`); only those that are not 0 are stored, under ``"hard"``, so
    a default tree's manifest is what it was before the variant existed."""
    if not _is_int(scenes) or not 1 <= scenes <= MAX_SCENES:
        raise SynthParamError("scenes", f"expected an integer in 1..{MAX_SCENES}, got {scenes!r}")
    if not _is_int(frames_per_scene) or not 1 <= frames_per_scene <= 99999:
        raise SynthParamError(
            "frames_per_scene", f"expected an integer in 1..99999, got {frames_per_scene!r}"
        )
    size = list(size)
    if len(size) != 2 or not all(_is_int(v) and v >= MIN_SIZE for v in size):
        raise SynthParamError(
            "size", f"expected [H, W] in pixels, both at least {MIN_SIZE}, got {size}"
        )
    if not _is_int(seed) or seed < 0:
        raise SynthParamError("seed", f"expected a non-negative integer, got {seed!r}")
    variations = [str(v) for v in variations]
    bad = [v for v in variations if v not in SUPPORTED_VARIATIONS]
    if not variations or bad or len(set(variations)) != len(variations):
        raise SynthParamError(
            "variations",
            f"expected distinct names from {', '.join(SUPPORTED_VARIATIONS)}, got {variations}",
        )
    try:
        active = H.check(dict(hard or {}))
    except ValueError as e:
        key, message = e.args
        raise SynthParamError(f"hard.{key}", message) from None
    params = {
        "scenes": int(scenes),
        "frames_per_scene": int(frames_per_scene),
        "size": [int(v) for v in size],
        "seed": int(seed),
        "variations": variations,
    }
    if active:
        params["hard"] = active
    return params


def resolve_params(
    scenes: int | None = None,
    frames_per_scene: int | None = None,
    size: Sequence[int] | None = None,
    seed: int | None = None,
    variations: Sequence[str] | None = None,
    hard: Mapping[str, float] | None = None,
) -> dict:
    """Validated parameters; those left as None take :class:`SynthConfig`'s defaults
    (``hard``: the knobs given, the others 0)."""
    d = SynthConfig()
    return _params(
        d.scenes if scenes is None else scenes,
        d.frames_per_scene if frames_per_scene is None else frames_per_scene,
        d.size if size is None else list(size),
        d.seed if seed is None else seed,
        d.variations if variations is None else variations,
        hard,
    )


# --------------------------------------------------------------------------- rendering


def write_sequence(root: Path, scene_index: int, name: str, variation: str, params: dict) -> int:
    """Render and write one scene x variation under ``root``; returns the number of files."""
    frames = params["frames_per_scene"]
    height, width = params["size"]
    scene = build_scene(params["seed"], scene_index, name, frames)
    hard = H.Hardness.from_params(params.get("hard"))
    intr = Intrinsics.for_size(height, width)
    rays = intr.ray_directions()
    yaw = variation_yaw(variation)
    base = root / name / variation
    frames_dir = base / "frames"
    intrinsics, extrinsics = [], []
    for frame in range(frames):
        mats = stereo_extrinsics(scene.camera0_centre(frame), yaw)
        rig_centre = 0.5 * (camera_pose(mats[0])[1] + camera_pose(mats[1])[1])
        for cam, world_to_cam in enumerate(mats):
            sensor = hard.sensor(params["seed"], scene_index, frame, cam, height, width)
            view = render_view(scene, frame, world_to_cam, intr, rig_centre, rays, hard=hard,
                               sensor=sensor)  # fmt: skip
            sub = f"Camera_{cam}"
            write_image(frames_dir / "rgb" / sub / f"rgb_{frame:05d}.jpg", view.rgb, JPEG_QUALITY)
            write_vkitti_depth(frames_dir / "depth" / sub / f"depth_{frame:05d}.png", view.depth)
            write_image(
                frames_dir / "classSegmentation" / sub / f"classgt_{frame:05d}.png",
                encode_vkitti_classes(view.labels, COLORS),
            )
            intrinsics.append((frame, cam, intr.f, intr.f, intr.cx, intr.cy))
            extrinsics.append((frame, cam, world_to_cam))
    write_vkitti_intrinsics(base / "intrinsic.txt", intrinsics)
    write_vkitti_extrinsics(base / "extrinsic.txt", extrinsics)
    write_vkitti_colors(base / "colors.txt", COLORS)
    return 6 * frames + len(_TEXT_FILES)


def _write_job(job: tuple) -> int:
    return write_sequence(*job)


# --------------------------------------------------------------------- tree handling


def read_manifest(root: str | os.PathLike) -> dict | None:
    """The manifest of a synthetic tree at ``root``, or None when there is none (or unreadable)."""
    path = Path(root) / MANIFEST_NAME
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    if not isinstance(data, dict) or data.get("generator") != GENERATOR:
        return None
    return data


def is_complete(root: str | os.PathLike, params: dict) -> bool:
    """Whether ``root`` holds every file of a tree generated with ``params``."""
    root = Path(root)
    frames = params["frames_per_scene"]
    for name in scene_names(params["scenes"]):
        for variation in params["variations"]:
            base = root / name / variation
            if not all((base / f).is_file() for f in _TEXT_FILES):
                return False
            for kind, pattern in _FRAME_DIRS:
                for cam in (0, 1):
                    try:
                        present = set(os.listdir(base / "frames" / kind / f"Camera_{cam}"))
                    except OSError:
                        return False
                    if not all(pattern.format(i) in present for i in range(frames)):
                        return False
    return True


def _is_up_to_date(root: Path, params: dict) -> bool:
    m = read_manifest(root)
    return (
        m is not None
        and m.get("generator_version") == GENERATOR_VERSION
        and m.get("params") == params
        and is_complete(root, params)
    )


def _check_target(out: Path) -> None:
    """Refuse to write over anything that is not an earlier synthetic tree."""
    if not out.exists():
        return
    if not out.is_dir():
        raise DataError(f"{out} exists and is not a folder; choose another output folder")
    if read_manifest(out) is None and any(out.iterdir()):
        raise DataError(
            f"{out} is not empty and holds no synthetic dataset ({MANIFEST_NAME} is missing); "
            f"refusing to overwrite it: choose another folder, or empty it first"
        )


_PARTIAL = re.compile(r"^\.(?P<name>.+)\.(partial|old)-(?P<pid>\d+)-[0-9a-f]+$")


def _remove_stale_siblings(out: Path) -> None:
    """Delete temporary folders left by killed runs (same name, owner process gone). A live
    owner, this process included, may still be writing its folder: it cleans up itself."""
    if not out.parent.is_dir():
        return
    for entry in out.parent.iterdir():
        m = _PARTIAL.match(entry.name)
        if m is None or m.group("name") != out.name or not entry.is_dir():
            continue
        pid = int(m.group("pid"))
        if process_alive(pid):
            continue
        log.info("removing %s, left by an interrupted run", entry)
        shutil.rmtree(entry, ignore_errors=True)


def _install(tmp: Path, out: Path, params: dict) -> None:
    """Rename the finished ``tmp`` tree to ``out``, replacing an earlier synthetic tree."""
    old = None
    if out.exists():
        _check_target(out)
        if any(out.iterdir()):
            old = out.with_name(f".{out.name}.old-{os.getpid()}-{secrets.token_hex(4)}")
            os.rename(out, old)
        else:
            out.rmdir()
    try:
        os.rename(tmp, out)
    except OSError:
        # another process installed the same tree meanwhile: keep theirs if it is the same
        if _is_up_to_date(out, params):
            shutil.rmtree(tmp, ignore_errors=True)
        else:
            if old is not None and not out.exists():
                os.rename(old, out)  # never leave the user without their earlier tree
            raise
    if old is not None:
        shutil.rmtree(old, ignore_errors=True)


def generate_dataset(
    out: str | os.PathLike,
    scenes: int | None = None,
    frames_per_scene: int | None = None,
    size: Sequence[int] | None = None,
    seed: int | None = None,
    variations: Sequence[str] | None = None,
    workers: int | None = None,
    hard: Mapping[str, float] | None = None,
) -> Path:
    """Generate a synthetic stereo dataset in the Virtual KITTI 2 layout at ``out``.

    Arguments left as None take :class:`~semstereo.config.SynthConfig`'s defaults.
    ``size`` is ``(H, W)`` in pixels; ``variations`` are Virtual KITTI 2 camera variations
    (``clone``, ``15-deg-left``, ...); the same seed gives byte-identical files. ``hard``
    sets the harder variant's knobs (:mod:`.hard`: ``low_texture``, ``reflective``,
    ``illumination``, ``noise``, ``repeated``; missing or 0 = off). ``workers``
    processes render scene x variation jobs in parallel (default: one per CPU core, at most
    one per job, and none for a small dataset); processes are spawned, so a script that
    calls this for a large dataset needs the usual ``if __name__ == "__main__":`` guard.
    The output never depends on ``workers``.

    ``out`` may be missing, empty, or an earlier synthetic tree (which is replaced); anything
    else raises :class:`~semstereo.errors.DataError`. Returns ``out``.
    """
    params = resolve_params(scenes, frames_per_scene, size, seed, variations, hard)
    out = Path(out).expanduser()
    _check_target(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    _remove_stale_siblings(out)
    tmp = out.with_name(f".{out.name}.partial-{os.getpid()}-{secrets.token_hex(4)}")
    names = scene_names(params["scenes"])
    jobs = [
        (tmp, i, name, variation, params)
        for i, name in enumerate(names)
        for variation in params["variations"]
    ]
    if workers is None:
        # spawning workers costs about a second: not worth it for a few small frames
        pixels = len(jobs) * params["frames_per_scene"] * params["size"][0] * params["size"][1]
        workers = 1 if pixels < _PARALLEL_MIN_PIXELS else min(usable_cpus(), len(jobs))
    workers = max(1, int(workers))
    start = time.perf_counter()
    log.info("generating %d synthetic sequences at %s (%d workers)", len(jobs), out, workers)
    try:
        tmp.mkdir()
        if workers == 1:
            counts = [_write_job(job) for job in jobs]
        else:
            with ProcessPoolExecutor(workers, mp_context=get_context("spawn")) as pool:
                counts = list(pool.map(_write_job, jobs))
        intr = Intrinsics.for_size(*params["size"])
        manifest = {
            "generator": GENERATOR,
            "generator_version": GENERATOR_VERSION,
            "format": "Virtual KITTI 2 (rgb jpg, depth png uint16 cm, classSegmentation png)",
            "params": params,
            "scenes": names,
            "files": {f"{j[2]}/{j[3]}": c for j, c in zip(jobs, counts)},
            "total_files": int(sum(counts)),
            "focal_px": intr.f,
            "principal_point_px": [intr.cx, intr.cy],
            "baseline_m": BASELINE,
        }
        # the manifest comes last: a tree without it is never taken for a complete one
        write_json(tmp / MANIFEST_NAME, manifest)
        _install(tmp, out, params)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    log.info("wrote %d files in %.1f s", manifest["total_files"], time.perf_counter() - start)
    return out


def _hard_mapping(hard: HardSynthConfig) -> dict[str, float]:
    return {key: getattr(hard, key) for key in H.RANGES}


def ensure_synthetic(
    root: str | os.PathLike, synth_cfg: SynthConfig, workers: int | None = None
) -> Path:
    """The synthetic dataset of ``synth_cfg`` at ``root``: reused if complete, else generated.

    A complete tree with the same parameters (and generator version) is reused as is; a tree
    from other parameters, or with files missing, is regenerated; a folder holding anything
    else raises :class:`~semstereo.errors.DataError` and is left untouched. ``workers``: as
    for :func:`generate_dataset`.
    """
    root = Path(root).expanduser()
    params = _params(
        synth_cfg.scenes,
        synth_cfg.frames_per_scene,
        list(synth_cfg.size),
        synth_cfg.seed,
        synth_cfg.variations,
        _hard_mapping(synth_cfg.hard),
    )
    if _is_up_to_date(root, params):
        log.info("reusing the synthetic dataset at %s", root)
        return root
    return generate_dataset(root, **params, workers=workers)
