"""``semstereo export --checkpoint CKPT --format onnx|torchscript --out FILE [--size HxW]
[--dynamic] [--opset N] [--outputs disp,sem,confidence] [--input-dtype float32|uint8]``.

The work is :func:`semstereo.engine.export.export_checkpoint`; this prints what was written
and the parity check, and exits 1 when the file's disparity differs from PyTorch's by more
than :data:`semstereo.engine.export.TOLERANCE_PX` (the file and its ``.json`` summary are
kept for inspection).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from semstereo.commands.args import parse_size
from semstereo.engine.export import TOLERANCE_PX, ExportResult, export_checkpoint


def describe(result: ExportResult) -> list[str]:
    """The lines the command prints for a finished export."""
    h, w = result.size
    sizes = f"any H, W >= {result.min_size}" if result.dynamic else f"{h}x{w} only"
    opset = f", opset {result.opset}" if result.opset else ""
    lines = [
        f"wrote {result.path} ({result.format}{opset}; inputs left, right [1, 3, H, W] RGB "
        f"0..255 {result.input_dtype}, {sizes}; outputs {', '.join(result.outputs)})"
    ]
    runner = "ONNX Runtime (CPU)" if result.format == "onnx" else "torch.jit.load"
    for check in result.checks:
        parts = [
            f"disp max |diff| {check.disp_diff:.2e} px ({check.disp_over} of "
            f"{check.disp_pixels} pixels above {TOLERANCE_PX} px)"
        ]
        for name, diff in check.max_diff.items():
            if name == "sem" and check.sem_mismatch is not None:
                parts.append(f"sem {check.sem_mismatch * 100:.3f} % of pixels differ")
            elif name != "disp":
                parts.append(f"{name} max |diff| {diff:.2e}")
        lines.append(
            f"checked with {runner} against PyTorch at {check.size[0]}x{check.size[1]}: "
            + "; ".join(parts)
        )
    return lines


def run(args: argparse.Namespace) -> int:
    outputs = [o.strip() for o in args.outputs.split(",") if o.strip()]
    result = export_checkpoint(
        Path(args.checkpoint),
        Path(args.out),
        fmt=args.format,
        size=parse_size(args.size),
        dynamic=args.dynamic,
        opset=args.opset,
        outputs=outputs,
        input_dtype=args.input_dtype,
    )
    for line in describe(result):
        print(line)
    if not result.passed:
        print(
            f"semstereo export: parity check failed: the exported disparity differs from "
            f"PyTorch's by {result.max_disp_diff:.4f} px (> {TOLERANCE_PX} px); {result.path} "
            "is kept for inspection but is not a faithful export",
            file=sys.stderr,
        )
        return 1
    print(f"parity ok: max disparity difference {result.max_disp_diff:.2e} px <= {TOLERANCE_PX}")
    return 0
