"""``semstereo synth --out DIR [--scenes N] [--frames-per-scene N] [--size HxW] [--seed S]
[--variations clone,15-deg-left] [--low-texture K] [--reflective R] [--illumination A]
[--noise SIGMA] [--repeated P]``: flags not given take SynthConfig's defaults (the harder
variant's knobs: 0, off).

The work is :func:`semstereo.data.synthetic.writer.generate_dataset`, called through its
module so that a replacement there (the tests make one) takes effect.
"""

from __future__ import annotations

import argparse
import time

from semstereo.commands.args import parse_size
from semstereo.config import HARD_SYNTH_RANGES
from semstereo.data.synthetic import writer
from semstereo.errors import CommandError, DataError


def run(args: argparse.Namespace) -> int:
    variations = None
    if args.variations is not None:
        variations = [v.strip() for v in args.variations.split(",") if v.strip()]
    size = None if args.size is None else parse_size(args.size)
    hard = {k: getattr(args, k) for k in HARD_SYNTH_RANGES if getattr(args, k, None) is not None}
    try:
        params = writer.resolve_params(
            args.scenes, args.frames_per_scene, size, args.seed, variations, hard
        )
    except writer.SynthParamError as e:
        flag = e.key.removeprefix("hard.").replace("_", "-")
        raise CommandError(f"--{flag}: {e.detail}") from None
    start = time.perf_counter()
    try:
        out = writer.generate_dataset(args.out, **params)
    except DataError as e:
        raise CommandError(str(e)) from None
    frames = params["scenes"] * len(params["variations"]) * params["frames_per_scene"]
    h, w = params["size"]
    print(
        f"wrote {frames} stereo frames ({params['scenes']} scenes x "
        f"{len(params['variations'])} variations x {params['frames_per_scene']} frames, "
        f"{w}x{h}) to {out} in {time.perf_counter() - start:.1f} s"
    )
    return 0
