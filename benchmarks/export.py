"""Benchmark 6: an exported ONNX file in ONNX Runtime (CPU) against the same model in PyTorch.

For each model (default: the demo model, ``configs/demo.yaml``, and FAMNet at width 1 built
directly from ``semstereo.models.realtime``), the model is wrapped and exported exactly as
``semstereo export --format onnx`` does it (:func:`semstereo.engine.export.export_model`, at
one size, weights as initialised: latency does not depend on their values) and the file is
checked against PyTorch. Then, interleaved in one process (common.interleaved_times), batch 1:

* ``eager``: the wrapper in PyTorch eager mode (the CPU-tuned cost-volume kernels), no grad;
* ``onnxruntime``: ``InferenceSession.run`` on the CPU execution provider, default graph
  optimisations, ``intra_op_num_threads`` = the torch thread count, one inter-op thread.

Both take the same raw 0..255 RGB pair and include the normalisation, padding and cropping.
Reported: median wall and CPU seconds of each, ``speedup`` = eager / ONNX Runtime (median
wall), the export time, the file size and the parity (largest disparity difference, px, and
the number of pixels above the command's 0.01 px).
"""

from __future__ import annotations

import argparse
import tempfile
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import torch
from torch import nn

from benchmarks.cli_args import add_common, emit, parse_size
from benchmarks.common import (
    interleaved_times,
    load_average,
    machine_info,
    median,
    num_threads,
    resolve_device,
    summary,
)
from semstereo.analysis.profile import count_parameters
from semstereo.config import Config, load_config
from semstereo.engine.export import DeployModel, export_model, stereo_sample
from semstereo.models import build_model
from semstereo.models.realtime import FAMNet

ModelFactory = Callable[[], tuple[nn.Module, Config]]


def demo_model() -> tuple[nn.Module, Config]:
    cfg = load_config("configs/demo.yaml")
    torch.manual_seed(cfg.seed)
    return build_model(cfg), cfg


def famnet_model() -> tuple[nn.Module, Config]:
    torch.manual_seed(0)
    return FAMNet(width=1.0, max_disp=192), Config()


MODELS: dict[str, ModelFactory] = {"demo": demo_model, "famnet": famnet_model}


def bench_export(
    *,
    models: dict[str, ModelFactory] | None = None,
    size: tuple[int, int] = (256, 512),
    runs: int = 5,
    warmup: int = 1,
    threads: int | None = 1,
) -> dict[str, Any]:
    """ONNX Runtime against PyTorch eager for every model; one JSON-ready dict."""
    import onnxruntime

    dev = resolve_device("cpu")
    models = models if models is not None else MODELS
    result: dict[str, Any] = {
        "benchmark": "export",
        "machine": machine_info(dev),
        "settings": {
            "size": list(size),
            "runs": runs,
            "warmup": warmup,
            "batch": 1,
            "threads": threads or torch.get_num_threads(),
        },
        "results": [],
    }
    result["machine"]["onnxruntime"] = onnxruntime.__version__
    with num_threads(threads), tempfile.TemporaryDirectory() as tmp:
        for name, factory in models.items():
            model, cfg = factory()
            model.eval()
            path = Path(tmp) / f"{name}.onnx"
            t0 = time.perf_counter()
            exported = export_model(model, cfg, path, fmt="onnx", size=size)
            export_s = time.perf_counter() - t0
            options = onnxruntime.SessionOptions()
            options.intra_op_num_threads = torch.get_num_threads()
            options.inter_op_num_threads = 1
            session = onnxruntime.InferenceSession(
                str(path), options, providers=["CPUExecutionProvider"]
            )
            deploy = DeployModel(model, mean=cfg.data.mean, std=cfg.data.std).eval()
            left, right = stereo_sample(size)
            tl, tr = torch.from_numpy(left), torch.from_numpy(right)

            def eager(deploy=deploy, tl=tl, tr=tr):
                with torch.no_grad():
                    return deploy(tl, tr)

            def ort(session=session, left=left, right=right):
                return session.run(None, {"left": left, "right": right})

            cpu: dict[str, list[float]] = {}
            times = interleaved_times(
                {"eager": eager, "onnxruntime": ort}, dev, warmup, runs, cpu_times=cpu
            )
            row = {
                "model": name,
                "params": count_parameters(model)[0],
                "export_s": round(export_s, 2),
                "onnx_mb": round(path.stat().st_size / 2**20, 2),
                "max_disp_diff_px": exported.max_disp_diff,
                "pixels_over_0.01px": exported.checks[0].disp_over,
                "pixels": exported.checks[0].disp_pixels,
                "eager": {
                    **summary(times["eager"]),
                    "cpu_median_s": round(median(cpu["eager"]), 6),
                },
                "onnxruntime": {
                    **summary(times["onnxruntime"]),
                    "cpu_median_s": round(median(cpu["onnxruntime"]), 6),
                },
            }
            row["speedup"] = round(median(times["eager"]) / median(times["onnxruntime"]), 3)
            result["results"].append(row)
    result["machine"]["load_avg_end"] = load_average()
    return result


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(description="ONNX Runtime (CPU) latency against PyTorch eager.")
    p.add_argument(
        "--models",
        default=",".join(MODELS),
        help=f"comma-separated, of: {', '.join(MODELS)} (default: all)",
    )
    p.add_argument("--size", type=parse_size, default=(256, 512), help="input HxW")
    p.add_argument("--runs", type=int, default=5)
    p.add_argument("--warmup", type=int, default=1)
    p.add_argument("--threads", type=int, default=1, help="torch and ONNX Runtime threads")
    add_common(p)
    a = p.parse_args(argv)
    names = [n for n in a.models.split(",") if n]
    unknown = [n for n in names if n not in MODELS]
    if unknown:
        p.error(f"unknown model {', '.join(unknown)}; choose from {', '.join(MODELS)}")
    if a.device not in ("auto", "cpu"):
        p.error("this benchmark runs on the CPU (ONNX Runtime's CPU execution provider)")
    result = bench_export(
        models={n: MODELS[n] for n in names},
        size=a.size,
        runs=a.runs,
        warmup=a.warmup,
        threads=a.threads,
    )
    return emit(result, a.out)


if __name__ == "__main__":
    raise SystemExit(main())
