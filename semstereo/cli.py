"""The ``semstereo`` command line: one entry point, one sub-command per job.

This module builds the parser tree only, so that ``--help`` is instant; the handler of a
command is ``run(args)`` of ``semstereo.commands.<command>``, imported when it runs. A
handler's :class:`~semstereo.errors.SemstereoError` becomes one line on stderr, exit status 2.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Callable
from pathlib import Path

from semstereo import __version__
from semstereo.errors import SemstereoError

EVAL_DATASETS = (
    "vkitti2",
    "kitti2015",
    "kitti2012",
    "sceneflow",
    "middlebury",
    "middeval3",
    "eth3d",
)
# one module of semstereo/commands/ per command, each with run(args) -> int
COMMANDS = (
    "train",
    "eval",
    "predict",
    "export",
    "synth",
    "ablate",
    "compare",
    "profile",
    "convert",
    "demo",
)


def _resolve(command: str) -> Callable[[argparse.Namespace], int]:
    """The handler of ``command``: ``semstereo.commands.<command>.run``, imported only when
    the command runs (it pulls in torch and the library)."""
    return importlib.import_module(f"semstereo.commands.{command}").run


# ------------------------------------------------------------------------------ parsers
def _add_overrides(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "overrides",
        nargs="*",
        metavar="key=value",
        help="dotted config overrides, e.g. train.max_steps=10 model.confidence.enabled=false",
    )


def _add_dataset_selection(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--dataset", choices=EVAL_DATASETS, help="evaluate this dataset instead of the config's"
    )
    p.add_argument("--data-root", help="root folder of --dataset, laid out as distributed")
    p.add_argument(
        "--split",
        default=None,
        help="named split of --dataset: train | val | test | all (every sample with ground truth)",
    )


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="semstereo",
        description="Joint semantic segmentation and stereo disparity training.",
    )
    parser.add_argument("--version", action="version", version=f"semstereo {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True

    p = sub.add_parser("train", help="train a model from a config", description="Train a model.")
    p.add_argument("config", help="YAML config file")
    _add_overrides(p)
    p.add_argument("--out", help="run folder (default: runs/<config name>)")
    p.add_argument(
        "--resume",
        nargs="?",
        const="latest",
        default=None,
        metavar="PATH",
        help="continue a run exactly: a checkpoint file, or the latest one in --out",
    )
    p.add_argument(
        "--init-from", metavar="PATH", help="start from these weights only (no optimizer state)"
    )

    p = sub.add_parser(
        "eval",
        help="evaluate a checkpoint, saved predictions or a classical method",
        description="Evaluate: a model (CONFIG --checkpoint), saved disparity PNGs (--predictions) "
        "or an OpenCV baseline (--method). Writes metrics.json and the per-class report.",
    )
    p.add_argument("config", nargs="?", help="YAML config (optional with --predictions/--method)")
    _add_overrides(p)
    p.add_argument("--checkpoint", help="semstereo checkpoint to evaluate")
    p.add_argument(
        "--method",
        metavar="NAME",
        help="classical OpenCV baseline: sgbm, bm, census, or a variant <bm|sgbm>_<canny_overlay|"
        "sobel|canny|coarse_to_fine> (docs/classical.md); all-classical: every one of them, "
        "one folder each and a table (classical.md, classical.csv)",
    )
    p.add_argument(
        "--methods",
        metavar="A,B,...",
        help="with --method all-classical: only these methods, in this order",
    )
    p.add_argument(
        "--predictions", metavar="DIR", help="score KITTI 16-bit PNGs named <sample_id>.png"
    )
    _add_dataset_selection(p)
    p.add_argument("--out", help="output folder (default: beside the checkpoint)")
    p.add_argument(
        "--save-predictions", action="store_true", help="write predictions/<sample_id>.png"
    )
    p.add_argument("--report-only", action="store_true", help="only rebuild the per-class report")
    p.add_argument(
        "--compare", metavar="RUN", help="also compare per class against another eval folder"
    )
    p.add_argument("--max-images", type=int, help="evaluate at most this many images")
    p.add_argument(
        "--variations",
        metavar="A,B",
        help="Virtual KITTI 2 variations of --dataset vkitti2, e.g. clone,fog (default: "
        "15-deg-left; with --split all every variation found)",
    )

    p = sub.add_parser(
        "predict",
        help="disparity, semantics and depth for image pairs, or a KITTI submission",
        description="Predict disparity (KITTI 16-bit PNG and .npy), colour maps, semantics, depth "
        "for two images or two folders (batched, streamed to disk; a pair that fails is named "
        "and the rest still run, exit 1), or write a KITTI test split as the benchmark server "
        "expects it (--kitti-submission).",
    )
    p.add_argument(
        "--checkpoint", required=True, help="semstereo checkpoint (its config picks the model)"
    )
    p.add_argument("--left", help="left image, or a folder of left images")
    p.add_argument("--right", help="right image, or a folder of right images")
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--focal", type=float, help="focal length in pixels (for depth)")
    p.add_argument("--baseline", type=float, help="stereo baseline in metres (for depth)")
    p.add_argument("--batch-size", type=int, default=1, help="pairs per forward pass")
    p.add_argument("--device", default="auto", help="auto (the GPU if any) | cpu | cuda | cuda:N")
    p.add_argument("--amp", action="store_true", help="bfloat16 autocast (CUDA only)")
    p.add_argument(
        "--kitti-submission",
        action="store_true",
        help="predict the test split of --dataset and zip it for the KITTI server",
    )
    p.add_argument("--dataset", choices=("kitti2015", "kitti2012"), help="with --kitti-submission")
    p.add_argument("--data-root", help="root of --dataset, laid out as distributed")

    p = sub.add_parser(
        "export",
        help="an ONNX or TorchScript file of a checkpoint's model, checked against PyTorch",
        description="Export a checkpoint's model for deployment: inputs left, right [1, 3, H, W] "
        "RGB 0..255 (normalisation and stride padding inside the graph), first output disp "
        "[1, 1, H, W] in pixels. The file is run after writing (ONNX Runtime on the CPU, or "
        "torch.jit.load) and compared with PyTorch; exit 1 if the disparity differs by more "
        "than 0.01 px.",
    )
    p.add_argument(
        "--checkpoint", required=True, help="semstereo checkpoint (its config picks the model)"
    )
    p.add_argument("--format", required=True, choices=("onnx", "torchscript"))
    p.add_argument("--out", required=True, help="file to write (.onnx / .pt)")
    p.add_argument(
        "--size", default="256x512", metavar="HxW", help="input size (with --dynamic: the example)"
    )
    p.add_argument("--dynamic", action="store_true", help="accept any H and W (ONNX only)")
    p.add_argument("--opset", type=int, default=None, help="ONNX opset (default: the exporter's)")
    p.add_argument(
        "--outputs",
        default="disp",
        help="comma-separated, disp first: disp, sem (class indices), sem_logits, confidence, "
        "or another output of the model",
    )
    p.add_argument(
        "--input-dtype",
        default="float32",
        choices=("float32", "uint8"),
        help="ONNX input type (TorchScript takes either)",
    )

    p = sub.add_parser(
        "synth",
        help="write synthetic street scenes in the Virtual KITTI 2 format",
        description="Write a synthetic dataset in the exact Virtual KITTI 2 on-disk format.",
    )
    p.add_argument("--out", required=True, help="output root (Scene01/, Scene02/, ...)")
    p.add_argument("--scenes", type=int, default=None, help="number of scenes")
    p.add_argument("--frames-per-scene", type=int, default=None, help="frames per scene")
    p.add_argument("--size", default=None, metavar="HxW", help="image size, e.g. 128x384")
    p.add_argument("--seed", type=int, default=None, help="random seed (same seed, same files)")
    p.add_argument("--variations", default=None, help="comma-separated, e.g. clone,15-deg-left")
    g = p.add_argument_group("the harder variant (docs/synthetic.md; 0 = off)")
    hard_flags = (
        ("low-texture", "share of every surface's texture contrast removed, 0-1"),
        ("reflective", "strength of the sky's mirror image on vehicles, 0-1"),
        ("illumination", "per-view exposure and brightness-ramp spread, 0-0.5"),
        ("noise", "Gaussian sensor noise per view, grey levels, 0-20"),
        ("repeated", "share of facades with fine periodic cladding, 0-1"),
    )
    for flag, text in hard_flags:
        g.add_argument(f"--{flag}", type=float, default=None, help=text)

    p = sub.add_parser(
        "ablate",
        help="train and evaluate every variant of a grid",
        description="Run an ablation grid: train + evaluate each variant, write one table.",
    )
    p.add_argument("grid", nargs="?", help="grid YAML (base config + variants of overrides)")
    p.add_argument("--seeds", type=int, default=1, help="seeds per variant")
    p.add_argument("--out", help="output folder (default: runs/ablate/<grid name>)")
    p.add_argument("overrides", nargs="*", metavar="key=value", help="overrides for every variant")
    p.add_argument("--reference", help="variant the effects are measured against (grid's)")
    p.add_argument(
        "--stat-method",
        choices=("auto", "seed_t", "hierarchical_bootstrap"),
        help="test of the effects (default: the grid's statistics.method, auto = seed_t with "
        ">= 2 seeds)",
    )
    g = p.add_argument_group("launchers")
    g.add_argument(
        "--launcher",
        choices=("local", "torchrun", "submitit"),
        default="local",
        help="local: this machine; torchrun: each run a DDP job; submitit: each run a Slurm job",
    )
    g.add_argument(
        "--jobs",
        type=int,
        help="runs at once (local, torchrun: default 1, one GPU (or --nproc-per-run) each; "
        "submitit: jobs in the queue at once, default all)",
    )
    g.add_argument("--nproc-per-run", type=int, default=1, help="torchrun processes per run")
    s = p.add_argument_group("Slurm (--launcher submitit; override the grid's launcher: block)")
    s.add_argument("--partition")
    s.add_argument("--account")
    s.add_argument("--gpus-per-node", type=int, help="GPUs per node of a run (one task each)")
    s.add_argument("--nodes", type=int)
    s.add_argument("--cpus-per-task", type=int)
    s.add_argument("--mem-gb", type=float)
    s.add_argument("--timeout-min", type=int, help="a job's time limit in minutes")
    s.add_argument("--max-requeues", type=int, help="resubmissions of a pre-empted run")
    s.add_argument("--cluster", choices=("slurm", "local"), help="local: jobs as processes here")
    s.add_argument(
        "--slurm-param",
        action="append",
        metavar="KEY=VALUE",
        help="an extra sbatch option (repeatable), e.g. qos=high",
    )
    p.add_argument("--run-cell", help=argparse.SUPPRESS)  # a launcher's worker

    p = sub.add_parser(
        "compare",
        help="per-class differences between two evaluations",
        description="Compare two eval folders per class (e.g. Baseline vs SGNet).",
    )
    p.add_argument("run_a", help="eval folder A (holds metrics.json)")
    p.add_argument("run_b", help="eval folder B")
    p.add_argument("--out", help="output folder (default: RUN_B/compare)")
    p.add_argument(
        "--force",
        action="store_true",
        help="compare even when the evaluation protocols differ (max_disp, split, ...)",
    )

    p = sub.add_parser(
        "profile",
        help="parameters, FLOPs, latency, training-step time, peak memory",
        description="Profile a model config.",
    )
    p.add_argument("config", help="YAML config")
    _add_overrides(p)
    p.add_argument("--size", default="256x512", metavar="HxW", help="input size")
    p.add_argument("--batch", type=int, default=1, help="batch size")
    p.add_argument("--train", action="store_true", help="also time a training step")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--runs", type=int, default=5, help="timed runs (median)")
    p.add_argument("--warmup", type=int, default=2, help="untimed warm-up runs")
    p.add_argument("--device", default="auto", help="auto | cpu | cuda")

    p = sub.add_parser(
        "convert",
        help="import an official PSMNet / GwcNet checkpoint",
        description="Convert an official PSMNet or GwcNet checkpoint into a semstereo checkpoint.",
    )
    p.add_argument("--format", required=True, choices=("psmnet", "gwcnet_g", "gwcnet_gc"))
    p.add_argument("src", help="official checkpoint (.tar / .ckpt)")
    p.add_argument("dst", help="semstereo checkpoint to write")
    p.add_argument(
        "--align-corners",
        choices=("true", "false"),
        default=None,
        help="upsampling the weights were trained with (PSMNet pre-2021: true)",
    )

    p = sub.add_parser(
        "demo",
        help="the main job: synthesise data, train a small SGNet on CPU, compare with SGBM",
        description="Synthesise (or reuse) the default dataset, train configs/demo.yaml, "
        "evaluate on held-out frames and print the metrics beside OpenCV SGBM's.",
    )
    p.add_argument(
        "--steps", type=int, default=None, help="training steps (default: the config's, 1200)"
    )
    p.add_argument(
        "--minutes",
        type=float,
        default=None,
        help="wall-clock cap on training (default: the config's train.max_minutes)",
    )
    p.add_argument("--out", help="run folder (default: runs/demo)")
    p.add_argument("--data", help="folder of the synthetic data (default: data/synthetic_vkitti2)")
    p.add_argument("--config", default=None, help="config to train (default: configs/demo.yaml)")
    p.add_argument("overrides", nargs="*", metavar="key=value", help="config overrides")
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    # key=value overrides may come after options too (train CONFIG --out DIR a.b=1)
    args, extra = parser.parse_known_args(argv)
    if extra:
        if hasattr(args, "overrides") and all("=" in e and not e.startswith("-") for e in extra):
            args.overrides = [*args.overrides, *extra]
        else:
            parser.error(f"unrecognized arguments: {' '.join(extra)}")
    # an optional CONFIG (eval) must not swallow the first key=value override
    config = getattr(args, "config", None)
    if args.command == "eval" and config and "=" in config and not Path(config).exists():
        args.overrides = [config, *args.overrides]
        args.config = None
    handler = _resolve(args.command)
    try:
        return int(handler(args) or 0)
    except SemstereoError as e:
        print(f"semstereo {args.command}: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"semstereo {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
