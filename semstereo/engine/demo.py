"""The demo: the main job, end to end, on a CPU (``semstereo demo`` prints what it returns).

1. Synthesise (or reuse) the embedded Virtual-KITTI-2-format street scenes under
   ``data/synthetic_vkitti2`` (``--data``).
2. Train ``configs/demo.yaml`` — a small SGNet with every SGNet module on (the semantic
   branch, the confidence module and the category-wise residual; the config's comments say
   which networks were measured for this budget and why this one) — for its
   ``train.max_steps`` (``--steps``; step milestones of the schedule scale with it), with
   ``train.max_minutes`` as a wall-clock cap (``--minutes``; when it strikes, the run
   checkpoints and the demo still evaluates), into a new run folder under ``runs/demo/``
   (``--out``). A fixed step count makes the recorded figures reproducible on any machine.
3. Evaluate on the held-out scene (Scene02, the SGNet split's validation scene) and score
   OpenCV SGBM and a constant-disparity baseline (the training set's median disparity) on the
   same frames through the same evaluator (SGBM searches the model's ``max_disp`` and its
   holes are filled as the KITTI devkit fills them).
4. Write ``<out>/demo_summary.json`` (``{"model": metrics, "sgbm": metrics, "constant":
   metrics}``, keys as metrics.json) and ``<out>/demo_preview.png`` (a few held-out frames:
   the model and SGBM side by side, :mod:`semstereo.engine.demo_preview`), and return them
   as a :class:`DemoResult`; :mod:`semstereo.commands.demo` prints one table, the per-class
   EPE and D1 of the model beside SGBM's (:func:`class_comparison`), where the model wins
   and loses (:func:`demo_goals`), and where the picture, the run folder and the TensorBoard
   logs are.

:func:`demo_config` is steps 1-2's set-up (the config with the budget and the data root),
:func:`run_demo` steps 2-4.
"""

from __future__ import annotations

import dataclasses
import json
import logging
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np
import torch

from semstereo.config import Config, DatasetSpec, load_config
from semstereo.data.batch import Batch, ModelOutput
from semstereo.data.build import build_dataset, collate_stereo
from semstereo.data.labels import get_label_set
from semstereo.engine.checkpoint import CheckpointManager
from semstereo.engine.demo_preview import PreviewFrame, write_preview
from semstereo.engine.evaluation import cropped, evaluate_classical, evaluate_raw, run_model
from semstereo.engine.run import model_from_checkpoint, run_training
from semstereo.errors import CommandError
from semstereo.metrics import fill_holes_kitti
from semstereo.osutil import write_json

log = logging.getLogger(__name__)

DEFAULT_DATA = Path("data") / "synthetic_vkitti2"
PREVIEW_NAME = "demo_preview.png"
PREVIEW_FRAMES = 3
# the classes of thin near structures the demo's goal names (SGBM's strength on this data)
THIN_CLASSES = ("Pole", "TrafficSign")


def default_config_path() -> Path:
    """configs/demo.yaml of the source tree (the package is installed editable)."""
    here = Path(str(resources.files("semstereo"))).parent / "configs" / "demo.yaml"
    if here.is_file():
        return here
    local = Path("configs") / "demo.yaml"
    if local.is_file():
        return local
    raise CommandError("configs/demo.yaml not found; pass --config or run from the repository")


def _with_root(specs: list[DatasetSpec], root: Path) -> list[DatasetSpec]:
    return [dataclasses.replace(s, root=str(root)) if s.name == "vkitti2" else s for s in specs]


def median_train_disparity(cfg: Config, max_samples: int = 64) -> float:
    """Median ground-truth disparity over (up to) the first training samples."""
    values = []
    for spec in cfg.data.train:
        ds = build_dataset(spec, cfg, train=False, pad_multiple=1)
        step = max(1, len(ds) // max_samples)
        for i in range(0, len(ds), step):
            raw = ds.load_raw(i)
            values.append(raw["disp"][raw["disp_valid"]])
    if not values:
        raise CommandError("the demo's training set has no ground truth")
    return float(np.median(np.concatenate(values)))


def with_budget(cfg: Config, steps: int | None, minutes: float | None) -> Config:
    """The demo's training budget: ``steps`` replaces ``train.max_steps`` and scales the
    schedule's step milestones with it (800 of 1000 stays at 80 %); ``minutes`` replaces the
    ``train.max_minutes`` cap."""
    t = cfg.train
    if steps is not None:
        if steps < 1:
            raise CommandError(f"--steps must be >= 1, got {steps}")
        schedule = t.schedule
        if schedule.unit == "step" and schedule.milestones:
            if not t.max_steps:
                raise CommandError("--steps needs train.max_steps in the config to scale from")
            scaled = [max(1, round(m * steps / t.max_steps)) for m in schedule.milestones]
            schedule = dataclasses.replace(schedule, milestones=scaled)
        t = dataclasses.replace(t, max_steps=steps, schedule=schedule)
    if minutes is not None:
        if minutes <= 0:
            raise CommandError(f"--minutes must be positive, got {minutes}")
        t = dataclasses.replace(t, max_minutes=minutes)
    if not t.max_steps and not t.max_minutes:
        raise CommandError("the demo needs a budget: train.max_steps or --minutes")
    return dataclasses.replace(cfg, train=t)


def demo_config(
    config_path: str | Path,
    overrides: Sequence[str] = (),
    *,
    steps: int | None = None,
    minutes: float | None = None,
    data_root: str | Path = DEFAULT_DATA,
) -> Config:
    """The demo's config: ``config_path`` with ``overrides``, the budget of
    :func:`with_budget`, and every ``vkitti2`` set of ``data.train`` / ``data.val`` read from
    (and generated at) ``data_root``."""
    cfg = load_config(config_path, list(overrides))
    cfg = with_budget(cfg, steps=steps, minutes=minutes)
    cfg = dataclasses.replace(
        cfg,
        data=dataclasses.replace(
            cfg.data,
            train=_with_root(cfg.data.train, Path(data_root)),
            val=_with_root(cfg.data.val, Path(data_root)),
        ),
    )
    if not cfg.data.val:
        raise CommandError(f"{config_path} has no data.val set to evaluate on")
    return cfg


@dataclass(frozen=True)
class DemoResult:
    """What :func:`run_demo` measured (``summary`` is also ``<out>/demo_summary.json``)."""

    out: Path  # the run folder
    val_spec: DatasetSpec  # the held-out set all three methods were scored on
    num_frames: int  # its images
    frame_size: tuple[int, int]  # H, W of its first image
    summary: dict[str, dict[str, Any]]  # {"model" | "sgbm" | "constant": metrics.json dict}
    stop_reason: str  # why training stopped (run.json)
    train_seconds: float  # training wall time (run.json)
    preview: Path | None  # <out>/demo_preview.png (None: preview_count=0)
    preview_ids: tuple[str, ...]  # the sample ids it shows, top to bottom


@dataclass(frozen=True)
class ClassComparison:
    """One class of the held-out frames, the model against SGBM (ground-truth labels)."""

    name: str
    pixels: int  # scored ground-truth pixels of the class
    share: float  # of all scored pixels, percent
    model_epe: float  # pixels
    sgbm_epe: float
    model_d1: float  # percent
    sgbm_d1: float

    @property
    def model_better(self) -> bool:
        """Lower EPE than SGBM's."""
        return self.model_epe < self.sgbm_epe


def class_comparison(model: dict[str, Any], sgbm: dict[str, Any]) -> list[ClassComparison]:
    """The classes both ``per_class`` blocks (metrics.json dicts) score, the most frequent
    first; ``share`` is of the pixels of these classes."""
    mine, theirs = model.get("per_class") or {}, sgbm.get("per_class") or {}
    names = [c for c, r in mine.items() if r.get("pixels") and (theirs.get(c) or {}).get("pixels")]
    total = sum(mine[c]["pixels"] for c in names)
    rows = [
        ClassComparison(
            name=c,
            pixels=int(mine[c]["pixels"]),
            share=100.0 * mine[c]["pixels"] / total,
            model_epe=float(mine[c]["epe"]),
            sgbm_epe=float(theirs[c]["epe"]),
            model_d1=float(mine[c]["d1"]),
            sgbm_d1=float(theirs[c]["d1"]),
        )
        for c in names
    ]
    return sorted(rows, key=lambda r: (-r.pixels, r.name))


def demo_goals(model: dict[str, Any], sgbm: dict[str, Any]) -> list[tuple[str, bool]]:
    """The demo's goals against SGBM as ``(what, met)``: a lower EPE and D1 on the held-out
    frames, and a lower EPE on each of :data:`THIN_CLASSES` that both score."""
    m, s = model["disparity"], sgbm["disparity"]
    goals = [("EPE", m["epe"] < s["epe"]), ("D1", m["d1"] < s["d1"])]
    by_name = {r.name: r for r in class_comparison(model, sgbm)}
    goals += [(f"{c} EPE", by_name[c].model_better) for c in THIN_CLASSES if c in by_name]
    return goals


def preview_indices(num_frames: int, count: int = PREVIEW_FRAMES) -> list[int]:
    """``count`` frame indices spread evenly over ``num_frames``, the first and the last
    included (all of them when there are fewer)."""
    if count <= 0 or num_frames <= 0:
        return []
    if count >= num_frames:
        return list(range(num_frames))
    if count == 1:
        return [0]
    return [round(i * (num_frames - 1) / (count - 1)) for i in range(count)]


def preview_frames(
    model: torch.nn.Module,
    cfg: Config,
    val_spec: DatasetSpec,
    indices: list[int],
    sgbm: dict[str, np.ndarray],
) -> list[PreviewFrame]:
    """The frames ``indices`` of ``val_spec`` with the model's disparity and semantics (one
    forward each, padded to the model's stride as in the evaluation) and SGBM's scored
    disparity from ``sgbm`` (``{sample_id: [H, W]}``)."""
    padded = build_dataset(val_spec, cfg, train=False, pad_multiple=model.stride)
    device = next(model.parameters()).device
    frames = []
    for i in indices:
        raw = padded.load_raw(i)
        batch = collate_stereo([padded[i]])
        meta = batch["meta"][0]
        inputs = {k: batch[k].to(device) for k in ("left", "right")}
        out = run_model(model, {**batch, **inputs}, amp=False)
        logits = out.get("sem_logits")
        if logits is None:  # a config without the semantic branch: no label anywhere
            sem_pred = np.full(raw["disp"].shape, 255, np.uint8)
        else:
            sem_pred = cropped(logits[0].argmax(0), meta).astype(np.uint8)
        frames.append(
            PreviewFrame(
                sample_id=meta["sample_id"],
                left=raw["left"],
                gt=raw["disp"],
                valid=raw["disp_valid"],
                model=cropped(out["disp"][0, 0], meta),
                sgbm=sgbm[meta["sample_id"]],
                sem_pred=sem_pred,
                sem_true=raw.get("sem"),
            )
        )
    return frames


def run_demo(
    cfg: Config,
    out: str | Path,
    *,
    progress: Callable[[str], None] = log.info,
    preview_count: int = PREVIEW_FRAMES,
) -> DemoResult:
    """Train ``cfg`` into ``out``, then score the model, OpenCV SGBM and a constant disparity
    (the training set's median) on the first ``data.val`` set through the same evaluator, and
    draw ``preview_count`` of its frames into ``<out>/demo_preview.png``. ``progress`` hears
    what is about to start (the command prints it)."""
    out = Path(out)
    results = run_training(cfg, out)
    model_metrics = results[next(iter(results))]

    val_spec = cfg.data.val[0]
    dataset = build_dataset(val_spec, cfg, train=False, pad_multiple=1)
    chosen = preview_indices(len(dataset), preview_count)
    wanted = {dataset.sample_id(i) for i in chosen}
    sgbm_disp: dict[str, np.ndarray] = {}
    fill = cfg.eval.holes == "fill"

    def keep_sgbm(batch: Batch, outputs: ModelOutput) -> None:
        sample_id = batch["meta"][0]["sample_id"]
        if sample_id in wanted:  # the map as scored (eval.holes: fill as the KITTI devkit)
            disp = outputs["disp"][0, 0]
            sgbm_disp[sample_id] = (fill_holes_kitti(disp) if fill else disp).numpy()

    progress(f"scoring OpenCV SGBM and a constant disparity on the same {len(dataset)} frames ...")
    sgbm = evaluate_classical("sgbm", dataset, cfg, on_batch=keep_sgbm).compute()
    constant_value = median_train_disparity(cfg)
    constant = evaluate_raw(
        lambda raw: np.full(raw["left"].shape[:2], constant_value, np.float32), dataset, cfg
    ).compute()
    constant["constant_disparity"] = constant_value
    summary = {"model": model_metrics, "sgbm": sgbm, "constant": constant}
    write_json(out / "demo_summary.json", summary)

    preview = None
    if chosen:
        latest = CheckpointManager(out / "checkpoints").latest()
        if latest is None:
            raise CommandError(f"{out / 'checkpoints'} holds no checkpoint to draw the preview")
        model, _, _ = model_from_checkpoint(latest)
        frames = preview_frames(model, cfg, val_spec, chosen, sgbm_disp)
        palette = get_label_set(cfg.data.label_set).palette()
        preview = write_preview(out / PREVIEW_NAME, frames, max_disp=cfg.model.max_disp,
                                palette=palette)  # fmt: skip
    run = json.loads((out / "run.json").read_text())
    first = dataset.load_raw(0)["disp"].shape
    return DemoResult(
        out=out,
        val_spec=val_spec,
        num_frames=len(dataset),
        frame_size=(int(first[0]), int(first[1])),
        summary=summary,
        stop_reason=run["stop_reason"],
        train_seconds=run["train_seconds"],
        preview=preview,
        preview_ids=tuple(dataset.sample_id(i) for i in chosen),
    )
