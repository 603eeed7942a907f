"""A training run, assembled from named build steps; the run folder's contract and status.

A run folder holds::

    config.yaml            the resolved config (no base:, every key)
    train.log              the plain-text log
    tb/                    TensorBoard event files
    checkpoints/           step_0000100.pt ... (the last train.keep_last) and best.pt
    eval/step_0000100/<dataset>/metrics.json    every evaluation during training
    eval/step_0000100/<dataset>/per_image.csv   its per-image rows (write_per_image_csv)
    final_metrics.json     {dataset: metrics.json dict} of the last evaluation
    run.json               status: running | finished | failed | interrupted, steps, time

:func:`run_training` is what ``semstereo train``, ``semstereo demo`` and the ablation runner
call. It is a short sequence of build steps (Detectron2's ``DefaultTrainer`` habit), each a
function that can be read and tested on its own, in the order they run::

    prepare_run_folder   refuse to overwrite a run; the text log and config.yaml
    build_model          the network on its device, --init-from weights, channels-last
    build_loss           the LossComposer of the model's outputs
    wrap_distributed     SyncBatchNorm and DistributedDataParallel under torchrun
    build_optimizer      train.optimizer
    build_train_loader   the training set, its resumable sampler, the loader
    build_val_sets       data.val, padded to the model's stride; train.best_metric checked
    build_hooks          logging, evaluation, checkpoints
    resume_training      --resume: weights, optimiser, step and RNG from a checkpoint
    RunStatus            run.json and the SIGTERM / SIGINT / SIGUSR2 handlers around the loop

It refuses to start over a folder that already has checkpoints unless asked to resume, so no
run's progress is lost by a repeated command; Ctrl-C, SIGTERM (a cluster's pre-emption) or
SIGUSR2 (Slurm's time-limit warning) writes a checkpoint of the last completed step before the
process exits.
"""

from __future__ import annotations

import csv
import io
import logging
import random
import signal
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from types import FrameType, TracebackType
from typing import Any

import numpy as np
import torch
from torch.utils.data import DataLoader

from semstereo import __version__, models
from semstereo.checkpoint_io import load_checkpoint, load_model_state
from semstereo.config import Config, config_from_dict, save_config, to_dict
from semstereo.data import build as data_build
from semstereo.data.batch import Batch, ModelOutput
from semstereo.data.datasets.base import StereoDataset
from semstereo.data.datasets.mixed import MixedDataset
from semstereo.data.labels import get_label_set
from semstereo.engine import distributed as dist_utils
from semstereo.engine.checkpoint import CheckpointManager
from semstereo.engine.evaluation import evaluate_model
from semstereo.engine.hooks import (
    CheckpointHook,
    EvalHook,
    LoggingHook,
    RunLogger,
    setup_text_log,
    write_json,
)
from semstereo.engine.sampling import ResumableDistributedSampler, SeededDataset
from semstereo.engine.trainer import Hook, Trainer
from semstereo.errors import CheckpointError, CommandError, SemstereoError
from semstereo.losses import LossComposer
from semstereo.models.blocks import to_channels_last
from semstereo.models.convert import load_init_weights
from semstereo.osutil import atomic_write_text
from semstereo.visualize import denormalize, disparity_to_color, error_to_color, labels_to_color
from semstereo.visualize import overlay as blend

log = logging.getLogger("semstereo")


class TrainingInterrupted(SemstereoError):
    """Ctrl-C or SIGTERM: a checkpoint of the last completed step was written."""


# ----------------------------------------------------------------------------- build steps
def prepare_run_folder(
    cfg: Config, out_dir: Path, resume: str | None, info: dist_utils.DistInfo
) -> tuple[CheckpointManager, Path | None]:
    """Check that ``out_dir`` may be trained into, then start its text log and config.yaml.

    Returns the folder's checkpoint manager and the checkpoint to resume from (None for a new
    run). A folder that already holds checkpoints is refused unless ``resume`` is given.
    """
    manager = CheckpointManager(out_dir / "checkpoints", keep_last=cfg.train.keep_last)
    resume_path = resolve_resume(out_dir, resume)
    if resume_path is None and manager.latest() is not None:
        raise CommandError(
            f"{out_dir} already holds checkpoints ({manager.latest().name}); continue it with "
            "--resume, or pick another --out"
        )
    if cfg.train.max_steps == 0 and cfg.train.epochs == 0 and cfg.train.max_minutes == 0:
        raise CommandError("set train.max_steps, train.epochs or train.max_minutes")
    setup_text_log(out_dir, info.is_main)
    if info.is_main and resume_path is None:
        save_config(cfg, out_dir / "config.yaml")
    return manager, resume_path


def resolve_resume(out_dir: Path, resume: str | None) -> Path | None:
    """The checkpoint ``--resume`` means: a file, or ``latest`` in the run folder."""
    if resume is None:
        return None
    if resume != "latest":
        path = Path(resume)
        if not path.is_file():
            raise CommandError(f"--resume: checkpoint not found: {path}")
        return path
    latest = CheckpointManager(out_dir / "checkpoints").latest()
    if latest is None:
        raise CommandError(
            f"--resume: no checkpoint in {out_dir / 'checkpoints'}; start without --resume"
        )
    return latest


def seed_everything(seed: int) -> None:
    random.seed(seed)
    np.random.seed(seed % (1 << 32))
    torch.manual_seed(seed)


def build_model(cfg: Config, device: torch.device, init_from: str | None = None) -> torch.nn.Module:
    """``cfg.model`` on ``device``, with the weights of ``init_from`` (weights only) if given,
    and channels-last weights when ``train.channels_last`` asks for them."""
    model = models.build_model(cfg)
    if init_from:
        report = load_init_weights(model, init_from, cfg.model.init_format)
        log.info("initialised from %s: %s", init_from, report)
    model.to(device)
    if cfg.train.channels_last:
        to_channels_last(model)  # 2D and 3D weights (model.to(memory_format=...) fails on 3D)
    return model


def build_loss(cfg: Config, model: torch.nn.Module) -> LossComposer:
    """The loss terms of ``cfg.loss`` for the outputs ``model`` names."""
    return LossComposer.from_config(cfg, model)


def wrap_distributed(
    cfg: Config, model: torch.nn.Module, device: torch.device, info: dist_utils.DistInfo
) -> torch.nn.Module:
    """Under torchrun: SyncBatchNorm (``train.sync_bn``) and DistributedDataParallel."""
    if not info.enabled:
        return model
    if cfg.train.sync_bn:
        model = torch.nn.SyncBatchNorm.convert_sync_batchnorm(model)
    return torch.nn.parallel.DistributedDataParallel(
        model, device_ids=[device.index] if device.type == "cuda" else None
    )


def build_optimizer(cfg: Config, params) -> torch.optim.Optimizer:
    """``train.optimizer``: ``adam``, ``adamw`` or ``sgd`` (the learning rate is set per step)."""
    o = cfg.train.optimizer
    if o.name == "adam":
        return torch.optim.Adam(params, lr=o.lr, betas=tuple(o.betas), weight_decay=o.weight_decay)
    if o.name == "adamw":
        return torch.optim.AdamW(params, lr=o.lr, betas=tuple(o.betas), weight_decay=o.weight_decay)
    return torch.optim.SGD(params, lr=o.lr, momentum=o.momentum, weight_decay=o.weight_decay)


def build_train_loader(cfg: Config, info: dist_utils.DistInfo) -> tuple[MixedDataset, DataLoader]:
    """``data.train`` and its loader. The sampler (one per process) makes the data order a
    function of (seed, epoch, position), and :class:`SeededDataset` the augmentation, so a
    resumed run sees the same batches as an uninterrupted one."""
    train_set = data_build.build_train_set(cfg)
    sampler = ResumableDistributedSampler(
        train_set, num_replicas=info.world_size, rank=info.rank, shuffle=True, seed=cfg.seed
    )
    loader = data_build.build_train_loader(cfg, dataset=SeededDataset(train_set), sampler=sampler)
    return train_set, loader


def build_val_sets(cfg: Config, stride: int) -> dict[str, StereoDataset]:
    """``data.val`` as {name: dataset}, padded to ``stride``; ``train.best_metric`` must name
    one of them (checked here, before any step is trained)."""
    val_sets = data_build.build_val_sets(cfg, pad_multiple=stride)
    best = cfg.train.best_metric
    if best and not any(best.startswith(f"val/{name}/") for name in val_sets):
        raise CommandError(
            f"train.best_metric={best!r} names no validation set of this run "
            f"({', '.join(val_sets) or 'data.val is empty'}); use val/<set>/<metric>, e.g. "
            f"val/{next(iter(val_sets), 'vkitti2')}/epe, or train.best_metric=''"
        )
    return val_sets


def build_validation(
    cfg: Config,
    val_sets: dict[str, StereoDataset],
    out_dir: Path,
    device: torch.device,
    info: dist_utils.DistInfo,
) -> Callable[[torch.nn.Module, int], dict[str, dict]]:
    """``evaluate(model, step) -> {name: metrics.json dict}`` over every validation set; rank
    0 writes ``eval/step_NNNNNNN/<name>/metrics.json``. Every rank must call it."""

    def evaluate(net: torch.nn.Module, step: int) -> dict[str, dict]:
        results = {}
        for name, ds in val_sets.items():
            evaluator = evaluate_model(net, ds, cfg, device)
            metrics = evaluator.compute()
            results[name] = metrics
            if info.is_main:
                folder = out_dir / "eval" / f"step_{step:07d}" / name
                write_json(folder / "metrics.json", metrics)
                write_per_image_csv(folder / PER_IMAGE_CSV, evaluator.per_image())
        return results

    return evaluate


PER_IMAGE_CSV = "per_image.csv"


def write_per_image_csv(path: Path, rows: list[dict[str, Any]]) -> Path:
    """The evaluator's per-image rows as a CSV, one row per image in the rows' order.

    Columns: ``sample_id`` first, then every key of the rows in first-seen order (``dataset``,
    ``pixels``, ``epe``, ``d1``, ``bad1`` .. and any band columns such as ``epe_0-2``); floats
    in full precision (``repr``), an empty cell for None. The ablation runner pairs these rows
    by ``sample_id`` across variants. Written atomically.
    """
    columns = ["sample_id"]
    for row in rows:
        columns += [key for key in row if key not in columns]
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(columns)
    for row in rows:
        values = (row.get(key) for key in columns)
        writer.writerow(["" if v is None else repr(v) if isinstance(v, float) else v
                         for v in values])  # fmt: skip
    return atomic_write_text(path, buf.getvalue())


def image_panel(cfg: Config, max_disp: float) -> Callable[[Batch, ModelOutput], dict]:
    """TensorBoard images of a batch's first sample: views, disparities, error, semantics."""
    palette = get_label_set(cfg.data.label_set).palette()

    def make(batch: Batch, outputs: ModelOutput) -> dict[str, np.ndarray]:
        left = denormalize(batch["left"][0], cfg.data.mean, cfg.data.std)
        pred = outputs["disp"][0, 0].float().cpu().numpy()
        gt = batch["disp"][0, 0].cpu().numpy()
        valid = batch["disp_valid"][0, 0].cpu().numpy()
        images = {
            "left": left,
            "disp_pred": disparity_to_color(pred, max_disp),
            "disp_true": disparity_to_color(gt, max_disp, valid),
            "disp_error": error_to_color(pred, gt, valid),
        }
        if outputs.get("sem_logits") is not None:
            sem = outputs["sem_logits"][0].argmax(0).cpu().numpy()
            images["sem_pred"] = blend(left, labels_to_color(sem, palette))
        if bool(batch["has_sem"][0]):
            images["sem_true"] = blend(
                left, labels_to_color(batch["sem"][0].cpu().numpy(), palette)
            )
        return images

    return make


@dataclass
class RunHooks:
    """The trainer's hooks in calling order, and the two the run reads after the loop."""

    ordered: list[Hook]
    evaluation: EvalHook  # its history and last results are the run's final metrics
    checkpoint: CheckpointHook  # saves the last step when the run is interrupted


def build_hooks(
    cfg: Config,
    manager: CheckpointManager,
    logger: RunLogger,
    evaluate: Callable[[torch.nn.Module, int], dict[str, dict]],
    *,
    max_disp: float,
    with_eval: bool,
    progress: bool,
    info: dist_utils.DistInfo,
) -> RunHooks:
    """Logging (scalars, images, progress bar), evaluation (``train.eval_every``, the best
    checkpoint) and checkpoints (``train.ckpt_every``); only rank 0 writes files."""
    checkpoint = CheckpointHook(manager, cfg.train.ckpt_every, enabled=info.is_main)
    evaluation = EvalHook(
        evaluate,
        cfg.train.eval_every,
        logger,
        best_metric=cfg.train.best_metric,
        best_mode=cfg.train.best_mode,
        on_best=checkpoint.save_best,
    )
    logging_hook = LoggingHook(
        logger,
        cfg.train.log_every,
        cfg.train.image_every,
        image_panel(cfg, max_disp),
        progress=progress and info.is_main,
    )
    ordered: list[Hook] = [logging_hook, evaluation, checkpoint]
    if not with_eval:
        ordered.remove(evaluation)
    return RunHooks(ordered, evaluation, checkpoint)


def resume_training(
    trainer: Trainer, cfg: Config, path: Path, out_dir: Path, info: dist_utils.DistInfo
) -> None:
    """Continue exactly from the checkpoint ``path``: weights, optimiser, step, RNG states.

    A config that differs from the checkpoint's is logged by key; the run folder keeps the
    earlier ``config.yaml`` as ``config.until_step_NNNNNNN.yaml`` beside the new one.
    """
    # on the CPU: the RNG states must stay CPU tensors; the optimizer state follows the
    # parameters' device when loaded
    ckpt = load_checkpoint(path, map_location="cpu")
    diff = config_differences(ckpt.get("config", {}), to_dict(cfg))
    step = int(ckpt["step"])
    if diff:
        log.warning("resuming with a config that differs from the checkpoint's in: %s",
                    ", ".join(diff))  # fmt: skip
        # the run folder keeps the config its earlier steps were trained with
        earlier = out_dir / "config.yaml"
        if info.is_main and earlier.is_file():
            earlier.replace(out_dir / f"config.until_step_{step:07d}.yaml")
    if info.is_main:
        save_config(cfg, out_dir / "config.yaml")
    load_model_state(trainer.unwrapped, ckpt["model"], str(path))
    trainer.load_state(ckpt)
    log.info("resumed from %s at step %d", path, trainer.state.step)


def config_differences(a: dict, b: dict, prefix: str = "") -> list[str]:
    """Dotted keys whose values differ between two plain config dicts."""
    out = []
    for key in sorted(set(a) | set(b)):
        va, vb = a.get(key), b.get(key)
        if isinstance(va, dict) and isinstance(vb, dict):
            out += config_differences(va, vb, f"{prefix}{key}.")
        elif va != vb:
            out.append(f"{prefix}{key}")
    return out


# ------------------------------------------------------------------------------ run status
class RunStatus:
    """``run.json`` and the SIGTERM / SIGINT / SIGUSR2 handlers, for the loop's ``with`` block.

    Entering writes ``{"status": "running", "started": ...}`` and installs the handlers. The
    first signal sets ``trainer.stop_requested``: the loop stops after the current step, every
    DDP rank after the same one (the flag travels in the step's all-reduce), and its
    ``after_train`` hooks save that step. A second signal raises ``KeyboardInterrupt`` at once.

    Leaving the block:

    * normally, with a stop requested: ``interrupted``, raises :class:`TrainingInterrupted`;
    * normally otherwise: nothing yet; :meth:`finish` writes ``finished`` once the final
      metrics are on disk;
    * by ``KeyboardInterrupt``: ``save(trainer)`` writes a checkpoint of the last completed
      step (not after a second signal, which may have cut into an optimiser update), then
      ``interrupted`` and :class:`TrainingInterrupted`;
    * by any other exception: ``failed`` with the error, and the exception goes on.

    The previous handlers are back in every case. Only ``enabled`` (rank 0) writes run.json.
    """

    # SIGUSR2: what Slurm sends before a job's time limit when asked (submitit's default)
    SIGNALS = (signal.SIGTERM, signal.SIGINT) + tuple(
        s for s in (getattr(signal, "SIGUSR2", None),) if s is not None
    )

    def __init__(
        self,
        out_dir: Path,
        trainer: Trainer,
        save: Callable[[Trainer], None],
        *,
        enabled: bool = True,
    ) -> None:
        self.out_dir = out_dir
        self.trainer = trainer
        self.save = save
        self.enabled = enabled
        self.fields: dict[str, Any] = {}
        self.forced = False  # a second signal stopped the run at once
        self._previous: dict[int, Any] = {}

    def write(self, **fields: Any) -> None:
        """Update the status fields and write ``run.json`` (rank 0)."""
        self.fields.update(fields)
        if self.enabled:
            write_json(self.out_dir / "run.json", self.fields)

    def finish(self, **fields: Any) -> None:
        """``finished``, with the run's summary fields."""
        self.write(status="finished", **fields)

    def _on_signal(self, signum: int, frame: FrameType | None) -> None:
        # the first SIGTERM / Ctrl-C asks the loop to stop after the current step (the
        # checkpoint then holds a whole optimiser step); a second one stops at once
        trainer = self.trainer
        if trainer.stop_requested:
            self.forced = True
            raise KeyboardInterrupt
        trainer.stop_requested = True
        log.warning("stop requested: finishing step %d, then a checkpoint (again: stop now)",
                    trainer.state.step + 1)  # fmt: skip

    def __enter__(self) -> RunStatus:
        self.write(status="running", started=time.strftime("%Y-%m-%d %H:%M:%S"))
        self._previous = {s: signal.getsignal(s) for s in self.SIGNALS}
        for s in self.SIGNALS:
            signal.signal(s, self._on_signal)
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> bool:
        try:
            if exc_type is None:
                if self.trainer.stop_requested:  # the loop ended early on request, saved
                    raise self._interrupted(saved=True)
            elif issubclass(exc_type, KeyboardInterrupt):
                # raised outside a step's optimiser update (the handler's second signal
                # excepted, which may have cut into one: its state is not saved)
                if not self.forced:
                    self.save(self.trainer)
                raise self._interrupted(saved=not self.forced) from None
            elif not issubclass(exc_type, TrainingInterrupted):
                self.write(
                    status="failed",
                    step=self.trainer.state.step,
                    error=f"{exc_type.__name__}: {exc}",
                )
        finally:
            for s in self.SIGNALS:
                signal.signal(s, self._previous[s])
        return False

    def _interrupted(self, saved: bool) -> TrainingInterrupted:
        step = self.trainer.state.step
        self.write(status="interrupted", step=step)
        what = "checkpoint written" if saved else "stopped at once, no new checkpoint written"
        return TrainingInterrupted(
            f"interrupted at step {step}; {what}. Continue with: "
            f"semstereo train CONFIG --out {self.out_dir} --resume"
        )


# ------------------------------------------------------------------------------ the run
def run_training(
    cfg: Config,
    out_dir: str | Path,
    resume: str | None = None,
    init_from: str | None = None,
    progress: bool = True,
) -> dict[str, Any]:
    """Train ``cfg`` into ``out_dir``; returns ``{dataset: metrics}`` of the final evaluation.

    ``resume``: a checkpoint path or ``"latest"`` (exact continuation: weights, optimiser, step,
    RNG). ``init_from``: weights only (overrides ``cfg.model.init_from``).
    """
    out_dir = Path(out_dir)
    info = dist_utils.env_info()
    device = dist_utils.select_device(cfg.train.device, info)
    dist_utils.setup(device, info)
    manager, resume_path = prepare_run_folder(cfg, out_dir, resume, info)
    log.info("semstereo %s: run %s on %s (world size %d)", __version__, out_dir, device,
             info.world_size)  # fmt: skip

    if cfg.train.num_threads > 0:
        torch.set_num_threads(cfg.train.num_threads)
    seed_everything(cfg.seed)
    init = None if resume_path is not None else (init_from or cfg.model.init_from)
    model = build_model(cfg, device, init_from=init)
    loss_fn = build_loss(cfg, model)
    model = wrap_distributed(cfg, model, device, info)
    optimizer = build_optimizer(cfg, model.parameters())
    train_set, loader = build_train_loader(cfg, info)
    unwrapped = dist_utils.unwrap(model)
    val_sets = build_val_sets(cfg, unwrapped.stride)
    log.info("training on %d samples (%d batches/epoch/process); validation: %s",
             len(train_set), len(loader),
             ", ".join(f"{k} ({len(v)})" for k, v in val_sets.items()) or "none")  # fmt: skip

    logger = RunLogger(out_dir, enabled=info.is_main)
    hooks = None
    try:
        evaluate = build_validation(cfg, val_sets, out_dir, device, info)
        hooks = build_hooks(cfg, manager, logger, evaluate, max_disp=unwrapped.max_disp,
                            with_eval=bool(val_sets), progress=progress, info=info)  # fmt: skip
        trainer = Trainer(cfg, model, optimizer, loss_fn, loader, device, hooks.ordered, info)
        if resume_path is not None:
            resume_training(trainer, cfg, resume_path, out_dir, info)
        with RunStatus(out_dir, trainer, hooks.checkpoint.save, enabled=info.is_main) as status:
            trainer.train()
    finally:
        for hook in hooks.ordered if hooks is not None else ():
            if isinstance(hook, LoggingHook):  # an error's message must not land on the bar
                hook.close()
        logger.close()

    history = hooks.evaluation.history
    results = hooks.evaluation.last_results
    if info.is_main:
        write_json(out_dir / "final_metrics.json", results)
    status.finish(
        step=trainer.state.step,
        stop_reason=trainer.stop_reason,
        train_seconds=round(trainer.elapsed(), 2),
        skipped_steps=trainer.state.skipped_steps,
        best_metric=cfg.train.best_metric or None,
        best_value=trainer.state.best_value,
        best_step=trainer.state.best_step,
        final=history[-1] if history else {},
    )
    dist_utils.barrier()
    return results


def model_from_checkpoint(
    path: str | Path, device: torch.device | str = "cpu"
) -> tuple[torch.nn.Module, Config, dict]:
    """Build the model a checkpoint's stored config describes and load its weights."""
    ckpt = load_checkpoint(path, map_location="cpu")
    if not isinstance(ckpt.get("config"), dict):
        raise CheckpointError(f"{path}: checkpoint has no stored config")
    cfg = config_from_dict(ckpt["config"], source=f"config stored in {path}")
    model = models.build_model(cfg)
    load_model_state(model, ckpt["model"], str(path))
    model.to(device).eval()
    return model, cfg, ckpt
