"""``semstereo demo [--steps N] [--minutes M] [--out DIR] [--data DIR] [--config FILE]
[key=value ...]``: the main job (:mod:`semstereo.engine.demo`).

It prints the model it trains (network, parameters, FLOPs per held-out frame), the training
progress (:class:`~semstereo.engine.hooks.LoggingHook`: a bar in a terminal, plain lines
elsewhere), and at the end one table beside OpenCV SGBM and a constant disparity, the
per-class EPE and D1 of the model beside SGBM's, which goals the model meets, where the
picture of a few held-out frames is, the run folder and the TensorBoard command.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import torch

from semstereo.analysis.profile import count_flops, count_parameters
from semstereo.config import Config
from semstereo.engine.demo import (
    DEFAULT_DATA,
    ClassComparison,
    DemoResult,
    class_comparison,
    default_config_path,
    demo_config,
    demo_goals,
    run_demo,
)
from semstereo.models import build_model


def run(args: argparse.Namespace) -> int:
    config_path = Path(args.config) if args.config else default_config_path()
    data_root = Path(args.data) if args.data else DEFAULT_DATA
    cfg = demo_config(
        config_path, args.overrides, steps=args.steps, minutes=args.minutes, data_root=data_root
    )
    out = Path(args.out) if args.out else Path("runs") / "demo" / time.strftime("%Y%m%d-%H%M%S")

    t0 = time.monotonic()
    print(f"semstereo demo: data {data_root} (generated on first use), run folder {out}")
    t = cfg.train
    cap = f", at most {t.max_minutes:g} min" if t.max_minutes else ""
    network = describe_network(cfg)
    model = build_model(cfg)  # random weights: for its size (parameters, FLOPs) only
    print(f"model: {network}, {count_parameters(model)[0]:,} parameters")
    print(f"training {config_path.name} for {t.max_steps} steps{cap} on {t.device} ...")
    result = run_demo(cfg, out, progress=print)

    val = result.val_spec
    h, w = result.frame_size
    print()
    print(f"held-out frames: {val.name} split '{val.split}', {result.num_frames} images of {h}x{w}")
    print(summary_table(result.summary))
    print()
    print("per-class error, the model beside SGBM (ground-truth labels):")
    print(class_table(class_comparison(result.summary["model"], result.summary["sgbm"])))
    print()
    for line in verdict_lines(result):
        print(line)
    print(f"model: {network}, {model_size_line(model, (h, w))}")
    if result.preview is not None:
        print(f"picture: {result.preview} ({', '.join(result.preview_ids)})")
    print(f"training: {result.stop_reason} in {result.train_seconds / 60:.1f} min; "
          f"total time {(time.monotonic() - t0) / 60:.1f} min.")  # fmt: skip
    print(f"run folder: {out}   summary: {out / 'demo_summary.json'}")
    print(f"TensorBoard: tensorboard --logdir {out / 'tb'}")
    return 0


def describe_network(cfg: Config) -> str:
    """``psmnet (width 0.25, ...) + SGNet's semantic branch, ...`` (the network and its modules)."""
    m = cfg.model
    name = m.backbone if m.network == "stereo_net" else m.network
    on = [what for what, enabled in (("semantic branch", m.semantic.enabled),
                                     ("confidence", m.confidence.enabled),
                                     ("residual", m.residual.enabled)) if enabled]  # fmt: skip
    modules = f" + SGNet's {', '.join(on)}" if on else ""
    return f"{name} (width {m.width:g}, max disparity {m.max_disp}){modules}"


def model_size_line(model: torch.nn.Module, size: tuple[int, int]) -> str:
    """``3,153,126 parameters, 5.17 GFLOPs per 128x384 frame`` (FLOPs of one inference,
    2 per multiply-add, counted as ``semstereo profile`` counts them)."""
    model.eval()
    h, w = size
    left = torch.zeros(1, 3, h, w)
    flops = count_flops(model, left, left)
    return (f"{count_parameters(model)[0]:,} parameters, {flops / 1e9:.2f} GFLOPs per {h}x{w} "
            "frame (2 per multiply-add)")  # fmt: skip


def summary_table(summary: dict[str, dict]) -> str:
    """One row per method of ``summary`` (metrics.json dicts): EPE, D1, bad3, mIoU."""
    rows = [("method", "EPE px", "D1 %", "bad3 %", "mIoU %")]
    for name, m in summary.items():
        d = m["disparity"]
        miou = (m.get("semantic") or {}).get("miou")
        rows.append(
            (
                name,
                f"{d['epe']:.3f}",
                f"{d['d1']:.2f}",
                f"{d['bad3']:.2f}",
                "-" if miou is None else f"{miou:.1f}",
            )
        )
    return _align(rows)


def class_table(rows: list[ClassComparison]) -> str:
    """The per-class comparison, one class a line, the most frequent first."""
    table = [("class", "pixels %", "EPE model", "EPE SGBM", "D1 model", "D1 SGBM", "lower EPE")]
    for r in rows:
        table.append(
            (
                r.name,
                f"{r.share:.1f}",
                f"{r.model_epe:.3f}",
                f"{r.sgbm_epe:.3f}",
                f"{r.model_d1:.2f}",
                f"{r.sgbm_d1:.2f}",
                "model" if r.model_better else "SGBM",
            )
        )
    return _align(table)


def verdict_lines(result: DemoResult) -> list[str]:
    """Which goals the model meets against SGBM, and where it wins and loses by class."""
    model, sgbm = result.summary["model"], result.summary["sgbm"]
    goals = demo_goals(model, sgbm)
    met = [what for what, ok in goals if ok]
    missed = [what for what, ok in goals if not ok]
    lines = []
    if not missed:
        lines.append(f"the model beats SGBM on {_and(met)}.")
    else:
        lines.append(
            f"the model does not beat SGBM on {_and(missed)}"
            + (f" (it does on {_and(met)})." if met else ".")
        )
    rows = class_comparison(model, sgbm)
    wins = [r for r in rows if r.model_better]
    losses = [r for r in rows if not r.model_better]
    if wins:
        share = sum(r.share for r in wins)
        lines.append(f"lower EPE than SGBM on {', '.join(r.name for r in wins)} "
                     f"({share:.0f} % of the pixels)")  # fmt: skip
    if losses:
        share = sum(r.share for r in losses)
        lines.append(f"higher EPE than SGBM on {', '.join(r.name for r in losses)} "
                     f"({share:.0f} % of the pixels)")  # fmt: skip
    return lines


def _and(items: list[str]) -> str:
    return items[0] if len(items) == 1 else f"{', '.join(items[:-1])} and {items[-1]}"


def _align(rows: list[tuple[str, ...]]) -> str:
    """Columns padded to their widest cell (the first left-aligned), a rule under the head."""
    widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
    lines = ["  ".join(c.rjust(w) if i else c.ljust(w) for i, (c, w) in enumerate(zip(r, widths)))
             for r in rows]  # fmt: skip
    lines.insert(1, "-" * len(lines[0]))
    return "\n".join(lines)
