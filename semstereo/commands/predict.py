"""``semstereo predict --checkpoint PATH --left L --right R --out DIR [--focal F --baseline B]
[--batch-size N] [--device D] [--amp]`` and ``semstereo predict --checkpoint PATH
--kitti-submission --dataset kitti2015|kitti2012 --data-root R --out DIR``.

The work is :func:`semstereo.engine.predict.predict_pairs` and
:func:`semstereo.engine.submission.kitti_submission`; this prints one JSON line. A pair that
failed is one line on stderr naming the file, and the command exits 1 after processing the
rest.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from semstereo.engine.predict import predict_pairs
from semstereo.engine.submission import LAYOUTS, kitti_submission
from semstereo.errors import CommandError


def run(args: argparse.Namespace) -> int:
    if args.kitti_submission:
        return _submission(args)
    if args.dataset or args.data_root:
        raise CommandError("--dataset and --data-root go with --kitti-submission")
    if not (args.left and args.right):
        raise CommandError("predict needs --left and --right (or --kitti-submission)")
    result = predict_pairs(
        checkpoint=Path(args.checkpoint),
        left=Path(args.left),
        right=Path(args.right),
        out_dir=Path(args.out),
        focal=args.focal,
        baseline=args.baseline,
        device=args.device,
        batch_size=args.batch_size,
        amp=args.amp,
    )
    for failure in result.failures:
        print(f"semstereo predict: {failure.message}", file=sys.stderr)
    summary = {"pairs": len(result.written), "failed": len(result.failures), "out": str(args.out)}
    print(json.dumps(summary))
    if result.failures:
        names = ", ".join(str(f.left.name) for f in result.failures)
        print(f"semstereo predict: {len(result.failures)} pairs failed: {names}", file=sys.stderr)
        return 1
    return 0


def _submission(args: argparse.Namespace) -> int:
    if args.left or args.right:
        raise CommandError("--kitti-submission reads the test split: leave out --left/--right")
    if not (args.dataset and args.data_root):
        raise CommandError(
            f"--kitti-submission needs --dataset ({' or '.join(LAYOUTS)}) and --data-root"
        )
    if args.amp:
        # the disparity leaves a bfloat16 model rounded to 8 significant bits (whole pixels
        # above 128 px); the server's PNGs hold 1/256 px
        raise CommandError(
            "--amp does not go with --kitti-submission: bfloat16 rounds the disparity far "
            "more coarsely than the 1/256 px of the KITTI PNGs; leave --amp out"
        )
    result = kitti_submission(
        Path(args.checkpoint),
        args.dataset,
        Path(args.data_root),
        Path(args.out),
        device=args.device,
        batch_size=args.batch_size,
        amp=args.amp,
    )
    print(
        json.dumps(
            {"images": len(result.names), "zip": str(result.zip_path), "png": str(result.folder)}
        )
    )
    if not result.complete:
        expected = LAYOUTS[result.dataset].num_test_images
        print(
            f"semstereo predict: note: {len(result.names)} test images, the {result.dataset} "
            f"server expects {expected}",
            file=sys.stderr,
        )
    return 0
