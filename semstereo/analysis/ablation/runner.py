"""The ablation runner: every variant x seed of a grid, trained, profiled, resumable.

For each variant and seed ``k`` (0 .. seeds-1) :func:`run_grid` runs the grid's cell
(:mod:`.cell`): it trains into ``<out>/<variant>/seed_<k>``
(:func:`semstereo.engine.run.run_training`; its final evaluation on ``data.val`` is the run's
result, with its per-image rows), then profiles the model (parameters, FLOPs and inference time
per image at one size, batch 1, :func:`semstereo.analysis.profile.profile_model`) and caches that
in ``<out>/<variant>/seed_<k>/ablation_result.json``. Which process runs a cell is the
launcher's business (:mod:`.launchers`: this process, parallel workers, torchrun jobs, Slurm
jobs); everything else is the same for all of them. ``<out>`` gets ``ablation.md``,
``ablation.csv`` and ``ablation.json`` (:mod:`.table`, with the paired comparisons of
:mod:`.effects`), rewritten after every run, plus ``grid.yaml`` (the grid as run) and
``ablation.log``.

Resuming: a run whose ``run.json`` says ``finished``, that has ``final_metrics.json`` and its
per-image file, and whose cached profile has the same settings is never launched again; a run
folder with checkpoints that did not finish (interrupted, killed, failed, pre-empted) continues
from its latest checkpoint; a folder without checkpoints starts over. A folder whose stored
``config.yaml`` differs from the variant's config now is reported as failed (delete it, or use
another ``--out``) rather than mixed into the table. A run that raises (or whose worker dies)
is reported as failed with its error and the others still run. One process at a time may use
an output folder (``<out>/.ablate.lock``).
"""

from __future__ import annotations

import dataclasses
import os
import sys
import time
from collections.abc import Iterator, Mapping, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import yaml

from semstereo.analysis.ablation.cell import (
    ERROR_NAME,
    RESULT_NAME,
    Cell,
    device_name,
    extract_metrics,
    failed_record,
    make_cell,
    reusable_record,
    run_cell,
    run_is_finished,
    validation_size,
)
from semstereo.analysis.ablation.grid import STAT_METHODS, Grid, Variant, load_grid
from semstereo.analysis.ablation.launchers import (
    LAUNCHERS,
    InProcessLauncher,
    ProcessPoolLauncher,
    SubmititLauncher,
    visible_gpus,
)
from semstereo.analysis.ablation.table import (
    build_document,
    override_texts,
    shown_path,
    write_reports,
)
from semstereo.config import Override
from semstereo.engine.run import TrainingInterrupted
from semstereo.errors import CommandError
from semstereo.osutil import atomic_write_text, process_alive, usable_cpus

__all__ = [
    "DEFAULT_OUT",
    "ERROR_NAME",
    "LOCK_NAME",
    "RESULT_NAME",
    "extract_metrics",
    "run_grid",
    "run_is_finished",
    "run_variant_seed",
    "validation_size",
]

LOCK_NAME = ".ablate.lock"
DEFAULT_OUT = Path("runs") / "ablate"


def run_variant_seed(
    grid: Grid, variant: Variant, seed: int, run_dir: Path, progress: bool = False
) -> dict[str, Any]:
    """Train (or resume, or reuse) one run in ``run_dir``, profile it; its record
    (:func:`~.cell.run_cell` of the grid's cell)."""
    cell = make_cell(grid, variant, seed, Path(run_dir).parent.parent)
    cell.run_dir = Path(run_dir)
    return run_cell(cell, progress)


@contextmanager
def _out_lock(out_dir: Path) -> Iterator[None]:
    """One ``ablate`` process per output folder (a stale lock of a dead process is taken)."""
    out_dir.mkdir(parents=True, exist_ok=True)
    path = out_dir / LOCK_NAME
    # the lock appears with its owner's pid already in it (written to a temporary file, then
    # hard-linked into place, which fails if the lock exists), so no reader sees it empty
    mine = out_dir / f".ablate.lock.{os.getpid()}.tmp"
    mine.write_text(str(os.getpid()))
    try:
        for _ in range(2):
            try:
                os.link(mine, path)
                break
            except FileExistsError:
                try:
                    pid = int(path.read_text().strip() or 0)
                except (OSError, ValueError):
                    pid = 0
                if pid and pid != os.getpid() and process_alive(pid):
                    raise CommandError(
                        f"{out_dir} is in use by another 'semstereo ablate' (process {pid}); "
                        f"wait for it or use another --out (remove {path} if that process is "
                        "gone)"
                    ) from None
                path.unlink(missing_ok=True)  # a dead owner's lock
        else:
            raise CommandError(f"could not take the lock {path}; another process keeps taking it")
    finally:
        mine.unlink(missing_ok=True)
    try:
        yield
    finally:
        path.unlink(missing_ok=True)


class _Reporter:
    """Progress lines on stderr and in ``<out>/ablation.log``."""

    def __init__(self, out_dir: Path, verbose: bool = True) -> None:
        self.path = out_dir / "ablation.log"
        self.verbose = verbose

    def __call__(self, message: str) -> None:
        line = f"{time.strftime('%Y-%m-%d %H:%M:%S')} {message}"
        with open(self.path, "a", encoding="utf-8") as f:
            f.write(line + "\n")
        if self.verbose:
            print(f"ablate: {message}", file=sys.stderr, flush=True)


def _short(record: dict) -> str:
    parts = []
    for key, fmt in (
        ("epe", "EPE {:.3f}"),
        ("d1", "D1 {:.2f}"),
        ("bad3", "bad3 {:.2f}"),
        ("miou", "mIoU {:.2f}"),
    ):
        if record.get(key) is not None:
            parts.append(fmt.format(record[key]))
    return ", ".join(parts)


def run_grid(
    grid_path: str | os.PathLike,
    out_dir: str | os.PathLike | None = None,
    seeds: int = 1,
    overrides: Sequence[str | Override] = (),
    progress: bool = False,
    verbose: bool = True,
    *,
    launcher: str | Any = "local",
    jobs: int | None = None,
    nproc_per_run: int = 1,
    slurm: Mapping[str, Any] | None = None,
    reference: str | None = None,
    stat_method: str | None = None,
) -> dict[str, Any]:
    """Run (or continue) every variant x seed of a grid; returns the ``ablation.json`` dict.

    Args:
        grid_path: the grid file. out_dir: default ``runs/ablate/<grid name>``.
        seeds: seeds per variant (0 .. seeds-1). overrides: ``key=value`` for every variant.
        progress: progress bars (in-process runs only). verbose: progress lines on stderr.
        launcher: ``local``, ``torchrun`` or ``submitit`` (or a launcher object of
            :mod:`.launchers`). jobs: runs at once (local/torchrun default 1; submitit
            default 0 = every job at once). nproc_per_run: torchrun processes per run.
        slurm: settings replacing the grid's ``launcher:`` block (its keys).
        reference, stat_method: replace the grid's ``reference`` and ``statistics.method``.

    Failed runs are in the result's ``failed`` list (and each variant's ``runs``); they do not
    stop the others. Ctrl-C (:class:`TrainingInterrupted`) writes the tables so far, then
    propagates.
    """
    if seeds < 1:
        raise CommandError(f"--seeds must be >= 1, got {seeds}")
    grid = _with_settings(load_grid(grid_path, overrides), reference, stat_method, slurm)
    out = Path(out_dir) if out_dir is not None else DEFAULT_OUT / grid.name
    runner, threads = _launcher(grid, launcher, jobs, nproc_per_run, out, progress)
    with _out_lock(out):
        say = _Reporter(out, verbose)
        atomic_write_text(out / "grid.yaml", _grid_record(grid, seeds, launcher))
        cells = [
            make_cell(grid, v, s, out, _launch_overrides(grid, v, threads))
            for v in grid.variants
            for s in range(seeds)
        ]
        tags = {c.rel_dir: f"[{i}/{len(cells)}] {c.variant} seed {c.seed}"
                for i, c in enumerate(cells, start=1)}  # fmt: skip
        say(f"grid {grid.path} ({len(grid.variants)} variants x {seeds} seeds) -> {out}")
        records: dict[str, list[dict]] = {}
        started: dict[str, float] = {}

        def announce(cell: Cell, what: str) -> None:
            started[cell.rel_dir] = time.monotonic()
            say(f"{tags[cell.rel_dir]}: {what}")

        def done(cell: Cell, record: dict) -> None:
            runs = [r for r in records.get(cell.variant, []) if r["seed"] != cell.seed]
            records[cell.variant] = sorted([*runs, record], key=lambda r: r["seed"])
            tag, status = tags[cell.rel_dir], record.get("status")
            if status == "finished":
                how = "trained" if record["trained"] else "reused"
                took = time.monotonic() - started.get(cell.rel_dir, time.monotonic())
                say(f"{tag}: {how}, {_short(record)} ({took:.1f} s)")
            elif status == "interrupted":
                say(f"{tag}: interrupted (its checkpoint is kept)")
            else:
                say(f"{tag}: FAILED: {record.get('error')}")
            write_reports(out, build_document(grid, seeds, records, out))

        todo = []
        for cell in cells:
            try:
                # a launcher on this machine knows the device its runs use; Slurm's do not
                here = device_name(cell.config.train.device) if runner.same_machine else None
                record = reusable_record(cell, here)
            except Exception as e:
                announce(cell, "checking its earlier results")
                done(cell, failed_record(cell, e))
                continue
            if record is None:
                todo.append(cell)
            else:
                announce(cell, "finished earlier, reusing its results")
                done(cell, record)
        try:
            runner.run(todo, done, announce)
        except TrainingInterrupted:
            write_reports(out, build_document(grid, seeds, records, out))
            stopped = [f"variant {r['variant']!r} seed {r['seed']}" for rs in records.values()
                       for r in rs if r.get("status") == "interrupted"]  # fmt: skip
            where = ", ".join(stopped) or "the grid"
            say(f"interrupted in {where}; rerun the same command to continue")
            raise TrainingInterrupted(
                f"interrupted in {where} (a checkpoint was written); run the same command "
                "again to continue where it stopped"
            ) from None
        doc = build_document(grid, seeds, records, out)
        write_reports(out, doc)
        say(f"table: {out / 'ablation.md'}")
    return doc


def _with_settings(
    grid: Grid,
    reference: str | None,
    stat_method: str | None,
    slurm: Mapping[str, Any] | None,
) -> Grid:
    """The grid with the command line's reference, statistics method and Slurm settings."""
    names = [v.name for v in grid.variants]
    if reference is not None and reference not in names:
        raise CommandError(f"--reference {reference!r} is not a variant of the grid: "
                           f"{', '.join(names)}")  # fmt: skip
    if stat_method is not None and stat_method not in STAT_METHODS:
        raise CommandError(
            f"--stat-method must be one of {', '.join(STAT_METHODS)}, got {stat_method!r}"
        )
    launcher = grid.launcher
    if slurm:
        known = {f.name for f in dataclasses.fields(launcher)}
        unknown = sorted(set(slurm) - known)
        if unknown:
            raise CommandError(
                f"unknown launcher settings {unknown}; known: {', '.join(sorted(known))}"
            )
        launcher = dataclasses.replace(launcher, **slurm)
    stats = grid.statistics
    if stat_method is not None:
        stats = dataclasses.replace(stats, method=stat_method)
    return dataclasses.replace(
        grid, reference=reference or grid.reference, statistics=stats, launcher=launcher
    )


def _launcher(
    grid: Grid, kind: str | Any, jobs: int | None, nproc: int, out: Path, progress: bool
) -> tuple[Any, int | None]:
    """The launcher object and the CPU threads per run it needs (None: leave the config's)."""
    if not isinstance(kind, str):
        return kind, None
    if kind not in LAUNCHERS:
        raise CommandError(f"--launcher must be one of {', '.join(LAUNCHERS)}, got {kind!r}")
    if jobs is not None and jobs < (0 if kind == "submitit" else 1):
        raise CommandError(f"--jobs must be >= 1, got {jobs}")
    if kind == "submitit":
        name = f"ablate-{grid.name}"
        return SubmititLauncher(grid.launcher, out / ".submitit", name=name, jobs=jobs or 0), None
    jobs = jobs or 1
    if kind == "local" and jobs == 1:
        return InProcessLauncher(progress), None
    per_run = nproc if kind == "torchrun" else 1
    on_gpu = any(device_name(c.train.device).startswith("cuda") for c in grid.configs.values())
    if on_gpu:
        gpus = visible_gpus()
        if jobs * per_run > len(gpus):
            raise CommandError(
                f"--jobs {jobs} x {per_run} GPU(s) per run needs {jobs * per_run} GPUs, but "
                f"{len(gpus)} are visible; use --jobs {max(1, len(gpus) // per_run)}"
            )
        slots = [",".join(gpus[i * per_run : (i + 1) * per_run]) for i in range(jobs)]
        threads = None
    else:
        slots, threads = None, max(1, usable_cpus() // (jobs * per_run))
    pool = ProcessPoolLauncher(jobs=jobs, torchrun=kind == "torchrun", nproc_per_run=nproc,
                               gpus=slots)  # fmt: skip
    return pool, threads


def _launch_overrides(grid: Grid, variant: Variant, threads: int | None) -> tuple[Override, ...]:
    if threads is None or grid.configs[variant.name].train.num_threads > 0:
        return ()
    return (Override("train.num_threads", threads, "the ablation launcher (CPU cores / jobs)"),)


def _grid_record(grid: Grid, seeds: int, launcher: str | Any) -> str:
    """``grid.yaml``: the grid as run (resolved base path, command-line overrides, seeds)."""
    data = {
        "name": grid.name,
        "grid": shown_path(grid.path),
        "base": shown_path(grid.base),
        "overrides": override_texts(grid.overrides),
        "command_line_overrides": override_texts(grid.cli_overrides),
        "seeds": seeds,
        "reference": grid.reference,
        "statistics": dataclasses.asdict(grid.statistics),
        "launcher": launcher if isinstance(launcher, str) else type(launcher).__name__,
        "variants": [
            {"name": v.name, "label": v.label, "overrides": override_texts(v.overrides)}
            for v in grid.variants
        ],
    }
    return yaml.safe_dump(data, sort_keys=False, allow_unicode=True)
