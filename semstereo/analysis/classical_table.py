"""The classical comparison table (``semstereo eval --method all-classical``).

Every registered classical method (``registry.CLASSICAL_METHODS``: OpenCV's BM, SGBM, census
and the classical-vs-deep report's variants on either matcher), or a chosen few, is scored on
one dataset by the same evaluator as the networks, and the results are set side by side as
in Roy and Dhillon's Tables I-IV:

* :func:`evaluate_classical_methods` writes one eval folder per method, ``<out>/<method>/``,
  exactly as ``semstereo eval --method NAME`` does (``metrics.json`` and the per-class
  report; ``predictions/`` on request), with a ``timing`` block added to ``metrics.json``,
  then ``<out>/classical.md`` and ``<out>/classical.csv``, and returns the table;
* :func:`classical_rows` makes the rows from ``metrics.json`` dicts, so a table is always
  the numbers of the methods' own files;
* :func:`write_classical_table` writes the two files.

Columns (``COLUMNS``): MAE, SD, RMSE, SAD (px), SSD (px^2), bad3, bad5, D1, density (%), all
from the ``disparity`` block of each ``metrics.json`` (the dataset's default reduction unless
``eval.reduction`` says otherwise; definitions in :mod:`semstereo.metrics.disparity`), and
the milliseconds per image of the method call, median and mean.

**Timing.** What is timed is the method call alone on each image pair: the function
registered under the method's name (the input transform such as Sobel or census, OpenCV's
matcher, a refinement), from the decoded uint8 images to the disparity map; not the image
reading, the hole filling or the scoring. It is wall time (``time.perf_counter``) in the
process that evaluates, one image at a time; the median says what a typical image costs,
the mean includes slow outliers (OpenCV's first call, another job on the machine). The
``timing`` block of ``metrics.json``::

    {"what": str, "images": int, "median_ms": float, "mean_ms": float,
     "min_ms": float, "max_ms": float}
"""

from __future__ import annotations

import datetime
import os
import platform
import statistics
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2

from semstereo.analysis.report import WorstImages, write_report
from semstereo.analysis.report.tables import md_table, write_csv
from semstereo.classical import num_disparities
from semstereo.config import Config
from semstereo.engine.evaluation import (
    base_dataset,
    chain_callbacks,
    dataset_kind,
    evaluate_classical,
    prediction_writer,
)
from semstereo.errors import ConfigError
from semstereo.metrics.protocol import resolve_max_disp
from semstereo.osutil import atomic_write_text, usable_cpus, write_json
from semstereo.registry import CLASSICAL_METHODS

ALL_CLASSICAL = "all-classical"  # the --method value that runs them all
TIMED = "the method call per image (input transform, OpenCV matcher, refinement), wall time"


@dataclass(frozen=True)
class Column:
    """One column of the table: ``key`` of the row, its header, which end is best, format."""

    key: str
    header: str
    best: str  # "min" or "max"
    fmt: str


COLUMNS: tuple[Column, ...] = (
    Column("mae", "MAE (px)", "min", ".3f"),
    Column("sd", "SD (px)", "min", ".3f"),
    Column("rmse", "RMSE (px)", "min", ".3f"),
    Column("sad", "SAD (px)", "min", ".1f"),
    Column("ssd", "SSD (px²)", "min", ".1f"),
    Column("bad3", "bad3 (%)", "min", ".2f"),
    Column("bad5", "bad5 (%)", "min", ".2f"),
    Column("d1", "D1 (%)", "min", ".2f"),
    Column("density", "density (%)", "max", ".1f"),
    Column("ms_median", "ms/image (median)", "min", ".1f"),
    Column("ms_mean", "ms/image (mean)", "min", ".1f"),
)
METRIC_KEYS = ("mae", "sd", "rmse", "sad", "ssd", "bad3", "bad5", "d1", "density")
CSV_COLUMNS = ("method", *(c.key for c in COLUMNS), "pixels", "num_images", "reduction", "holes")


@dataclass(frozen=True)
class ClassicalRow:
    """One method's line: ``values`` holds every ``COLUMNS`` key (None where unknown)."""

    method: str
    values: dict[str, float | None]
    pixels: int | None
    num_images: int
    reduction: str | None
    holes: str | None
    # the ground-truth cap of the evaluation protocol (``protocol.max_disp``), None = none
    max_disp_cap: float | None = None


@dataclass(frozen=True)
class ClassicalTable:
    """The rows and what the note under the table says (``note`` lines, Markdown)."""

    rows: list[ClassicalRow]
    note: list[str]

    def markdown(self) -> str:
        """The table (best value per column in bold) and its note."""
        return markdown_table(self.rows) + "\n\n" + "\n".join(f"* {line}" for line in self.note)


def timing_block(seconds: Sequence[float]) -> dict[str, Any]:
    """The ``timing`` block of ``metrics.json`` from each image's method time (seconds)."""
    ms = [1000.0 * s for s in seconds]
    return {
        "what": TIMED,
        "images": len(ms),
        "median_ms": statistics.median(ms) if ms else None,
        "mean_ms": statistics.fmean(ms) if ms else None,
        "min_ms": min(ms) if ms else None,
        "max_ms": max(ms) if ms else None,
    }


def classical_rows(metrics_by_method: Mapping[str, Mapping[str, Any]]) -> list[ClassicalRow]:
    """One row per method, in the mapping's order, from each method's ``metrics.json`` dict
    (its ``disparity`` block and, when present, its ``timing`` block)."""
    rows = []
    for method, metrics in metrics_by_method.items():
        d = metrics.get("disparity") or {}
        timing = metrics.get("timing") or {}
        values: dict[str, float | None] = {k: d.get(k) for k in METRIC_KEYS}
        values["ms_median"] = timing.get("median_ms")
        values["ms_mean"] = timing.get("mean_ms")
        rows.append(
            ClassicalRow(
                method=method,
                values=values,
                pixels=d.get("pixels"),
                num_images=int(metrics.get("num_images", 0)),
                reduction=d.get("reduction"),
                holes=d.get("holes"),
                max_disp_cap=(metrics.get("protocol") or {}).get("max_disp"),
            )
        )
    return rows


def best_values(rows: Sequence[ClassicalRow]) -> dict[str, float]:
    """The best value of each column over the rows (lowest, or highest for density); columns
    without any value are left out."""
    best = {}
    for col in COLUMNS:
        values = [r.values[col.key] for r in rows if r.values.get(col.key) is not None]
        if values:
            best[col.key] = min(values) if col.best == "min" else max(values)
    return best


def markdown_table(rows: Sequence[ClassicalRow]) -> str:
    """method x ``COLUMNS`` as a Markdown table; the best value of each column in bold (every
    row that reaches it, at the printed precision)."""
    best = best_values(rows)
    lines = []
    for r in rows:
        cells = [f"`{r.method}`"]
        for col in COLUMNS:
            v = r.values.get(col.key)
            if v is None:
                cells.append("-")
                continue
            text = f"{v:{col.fmt}}"
            cells.append(f"**{text}**" if text == f"{best[col.key]:{col.fmt}}" else text)
        lines.append(cells)
    return md_table(["method", *(c.header for c in COLUMNS)], lines)


def write_classical_table(table: ClassicalTable, out: str | Path) -> tuple[Path, Path]:
    """Write ``<out>/classical.md`` (title, table, note) and ``<out>/classical.csv`` (one row
    per method, full-precision numbers, empty cells for None); returns both paths."""
    out = Path(out)
    md = atomic_write_text(
        out / "classical.md", "# Classical stereo methods\n\n" + table.markdown() + "\n"
    )
    rows = [
        {
            "method": r.method,
            **r.values,
            "pixels": r.pixels,
            "num_images": r.num_images,
            "reduction": r.reduction,
            "holes": r.holes,
        }
        for r in table.rows
    ]
    return md, write_csv(out / "classical.csv", CSV_COLUMNS, rows)


def check_methods(methods: Sequence[str] | None) -> list[str]:
    """The methods to run: the given ones in their order (each registered, none twice), or
    every registered method (sorted) when None or empty."""
    if not methods:
        return CLASSICAL_METHODS.names()
    unknown = [m for m in methods if m not in CLASSICAL_METHODS]
    if unknown:
        raise ConfigError(
            f"unknown classical method(s) {', '.join(unknown)}; valid: "
            f"{', '.join(CLASSICAL_METHODS.names())}"
        )
    repeated = sorted({m for m in methods if list(methods).count(m) > 1})
    if repeated:
        raise ConfigError(f"classical method(s) listed twice: {', '.join(repeated)}")
    return list(methods)


def describe_machine() -> str:
    """CPU model, logical CPUs usable by this process, OS, Python and OpenCV (its threads)."""
    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as f:
            models = [line.split(":", 1)[1].strip() for line in f if line.startswith("model name")]
        cpu = models[0] if models else cpu
    except OSError:
        pass
    return (
        f"{cpu}, {usable_cpus()} logical CPUs, {platform.system()} {platform.release()}, "
        f"Python {platform.python_version()}, OpenCV {cv2.__version__} "
        f"({cv2.getNumThreads()} threads)"
    )


def load_average() -> float | None:
    """The 1-minute load average (None where the OS has none)."""
    try:
        return os.getloadavg()[0]
    except (AttributeError, OSError):
        return None


def machine_note(load_start: float | None, load_end: float | None) -> str:
    """The machine and how busy it was while the methods were timed."""
    text = f"Machine: {describe_machine()}"
    if load_start is None or load_end is None:
        return text + "."
    text += f"; 1-minute load average {load_start:.2f} at the start, {load_end:.2f} at the end"
    if max(load_start, load_end) > usable_cpus():
        text += " (more than the CPUs: other jobs shared the machine, so the times are inflated)"
    return text + "."


def disparity_range_note(cfg: Config) -> str:
    """The disparities each matcher searches, from ``baselines.*`` and ``model.max_disp``."""
    b, max_disp = cfg.baselines, cfg.model.max_disp
    ranges = {
        "BM and `bm_*`": num_disparities(b.bm.num_disparities, max_disp),
        "SGBM and `sgbm_*`": num_disparities(b.sgbm.num_disparities, max_disp),
        "`census`": num_disparities(b.census.sgbm.num_disparities, max_disp),
    }
    if len(set(ranges.values())) == 1:
        searched = f"every method searches 0..{next(iter(ranges.values())) - 1} px"
    else:
        searched = ", ".join(f"{who} search 0..{n - 1} px" for who, n in ranges.items())
    return (
        f"Disparity range: {searched} (`baselines.bm` / `.sgbm` / `.census.sgbm` "
        f"`num_disparities`; 0 = `model.max_disp` = {max_disp} rounded up to a multiple of 16), "
        "lowered on an image too narrow for it (a warning says so); coarse-to-fine refines "
        f"within ±{b.coarse_to_fine.delta} px of its matcher's value."
    )


def scored_note(rows: Sequence[ClassicalRow], source: Mapping[str, Any], dataset: str) -> str:
    """The note's first line: the images, the reduction, which pixels were scored."""
    reductions = sorted({r.reduction for r in rows if r.reduction})
    holes = sorted({r.holes for r in rows if r.holes})
    n = max((r.num_images for r in rows), default=0)
    where = dataset
    if source.get("split"):
        where += f", split `{source['split']}`"
    if source.get("root"):
        where += f", root `{source['root']}`"
    red = {
        "pixel": "`pixel` reduction: every image's pixels pooled, then divided (SAD and SSD "
        "are totals over the set)",
        "image": "`image` reduction: the mean of per-image values (SAD and SSD are the mean "
        "per-image totals)",
    }
    hole = {
        "fill": "every ground-truth pixel scored, a method's holes filled first as the KITTI "
        "devkit does; density is the share of the ground truth it gave a value",
        "skip": "only the ground-truth pixels each method gave a value scored (the report's "
        "selection, `eval.holes=skip`); density is the share of the ground truth it covered",
        "zero": "holes scored at disparity 0",
    }
    caps = sorted({r.max_disp_cap for r in rows if r.max_disp_cap is not None})
    capped = [f"only ground truth below {c:g} px scored (`eval.max_disp`)" for c in caps]
    return (
        f"{n} image{'s' if n != 1 else ''} of {where}; "
        + "; ".join(red.get(x, f"`{x}` reduction") for x in reductions)
        + "; "
        + "; ".join([*(hole.get(x, x) for x in holes), *capped])
        + "."
    )


def evaluate_classical_methods(
    dataset,
    cfg: Config,
    out: str | Path,
    *,
    methods: Sequence[str] | None = None,
    save_predictions: bool = False,
    source: Mapping[str, Any] | None = None,
    progress: Callable[[str], None] | None = None,
) -> ClassicalTable:
    """Score each classical method on ``dataset`` and write the folders and the table.

    Args:
        dataset: the evaluation set, built without eval padding (``pad_multiple=1``); at
            most ``cfg.eval.max_images`` of it are scored.
        cfg: the config (``baselines.*``, ``model.max_disp``, ``eval.*``, the label set).
        out: the folder that gets ``<method>/`` per method, ``classical.md``, ``classical.csv``.
        methods: registered method names, in table order; None = every one (sorted).
        save_predictions: also write ``<out>/<method>/predictions/<sample_id>.png``.
        source: the ``source`` block for each ``metrics.json`` (``split`` and ``root`` are
            named in the note; the dataset entry, ...); ``method`` is set per method.
        progress: hears one line per finished method.

    Returns:
        the table (rows in ``methods`` order), as written to ``classical.md``/``.csv``.
    """
    names = check_methods(methods)
    out = Path(out)
    source = dict(source or {})
    started = datetime.datetime.now()
    load_start = load_average()
    results: dict[str, dict[str, Any]] = {}
    for method in names:
        target = out / method
        writer = prediction_writer(target / "predictions") if save_predictions else None
        # ranked on the pixels the evaluator scores: the cap of eval.max_disp, resolved as
        # for a classical method of `semstereo eval` (its range is model.max_disp)
        cap = resolve_max_disp(cfg.eval.max_disp, dataset_kind(dataset), cfg.model.max_disp)
        gallery = WorstImages.from_config(cfg, max_disp=cap)
        seconds: list[float] = []
        evaluator = evaluate_classical(
            method, dataset, cfg, on_batch=chain_callbacks(writer, gallery), timings=seconds
        )
        metrics = evaluator.compute()
        metrics["source"] = {**source, "method": method}
        metrics["timing"] = timing_block(seconds)
        write_json(target / "metrics.json", metrics)
        report = write_report(
            target, metrics, evaluator=evaluator, dataset=dataset, cfg=cfg, gallery=gallery
        )
        results[method] = metrics
        if progress is not None:
            d, t = metrics.get("disparity", {}), metrics["timing"]
            line = (
                f"{method}: MAE {_num(d.get('mae'))} px, D1 {_num(d.get('d1'))} %, density "
                f"{_num(d.get('density'))} %, {_num(t['median_ms'])} ms/image -> {target}"
            )
            progress(line)
            if report.skipped:
                progress(f"  {report.skipped_plots_message()}")
    rows = classical_rows(results)
    name = str(getattr(base_dataset(dataset), "name", "")) or "the dataset"
    note = [
        scored_note(rows, source, name),
        disparity_range_note(cfg),
        f"Timing: {TIMED}, measured with `time.perf_counter` in the evaluating process, one "
        "image at a time; median and mean over the images. Hardware-dependent: compare only "
        "times from one table.",
        machine_note(load_start, load_average()),
        f"Written {started:%Y-%m-%d %H:%M} by `semstereo eval --method all-classical`; each "
        "method's folder holds its `metrics.json` and per-class report.",
    ]
    table = ClassicalTable(rows=rows, note=note)
    write_classical_table(table, out)
    return table


def _num(v: Any) -> str:
    return "n/a" if v is None else f"{v:.4g}"


__all__ = [
    "ALL_CLASSICAL",
    "COLUMNS",
    "ClassicalRow",
    "ClassicalTable",
    "Column",
    "best_values",
    "check_methods",
    "classical_rows",
    "describe_machine",
    "disparity_range_note",
    "evaluate_classical_methods",
    "markdown_table",
    "scored_note",
    "timing_block",
    "write_classical_table",
]
