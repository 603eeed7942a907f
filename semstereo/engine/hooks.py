"""The trainer's hooks: logging, evaluation and checkpoints (only rank 0 writes files)."""

from __future__ import annotations

import contextlib
import logging
import sys
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm
from tqdm.contrib.logging import logging_redirect_tqdm

from semstereo.checkpoint_io import make_checkpoint
from semstereo.config import to_dict
from semstereo.engine.checkpoint import CheckpointManager
from semstereo.engine.trainer import Hook, Trainer, is_better
from semstereo.errors import ConfigError
from semstereo.osutil import write_json  # noqa: F401  (re-exported for the engine)

log = logging.getLogger("semstereo")


class RunLogger:
    """TensorBoard scalars/images and a plain-text log in the run folder (rank 0 only)."""

    def __init__(self, out_dir: Path, enabled: bool = True) -> None:
        self.enabled = enabled
        self.writer = None
        if enabled:
            # lazy: tensorboard is a heavy import, and ranks other than 0 never need it
            from torch.utils.tensorboard import SummaryWriter

            self.writer = SummaryWriter(log_dir=str(out_dir / "tb"))

    def scalars(self, values: dict[str, float], step: int) -> None:
        if self.writer is None:
            return
        for name, value in values.items():
            if value is not None and np.isfinite(value):
                self.writer.add_scalar(name, float(value), step)

    def image(self, tag: str, rgb: np.ndarray, step: int) -> None:
        if self.writer is not None:
            self.writer.add_image(tag, rgb, step, dataformats="HWC")

    def flush(self) -> None:
        if self.writer is not None:
            self.writer.flush()

    def close(self) -> None:
        if self.writer is not None:
            self.writer.close()


def setup_text_log(out_dir: Path | None, is_main: bool) -> None:
    """Log lines to stderr and ``train.log`` on rank 0; warnings only on other ranks."""
    logger = logging.getLogger("semstereo")
    logger.setLevel(logging.INFO if is_main else logging.WARNING)
    logger.propagate = False
    for handler in list(logger.handlers):
        logger.removeHandler(handler)
        handler.close()
    fmt = logging.Formatter("%(asctime)s %(levelname)s %(message)s", "%Y-%m-%d %H:%M:%S")
    stream = logging.StreamHandler()
    stream.setFormatter(fmt)
    logger.addHandler(stream)
    if is_main and out_dir is not None:
        out_dir.mkdir(parents=True, exist_ok=True)
        file_handler = logging.FileHandler(out_dir / "train.log", encoding="utf-8")
        file_handler.setFormatter(fmt)
        logger.addHandler(file_handler)


def stderr_is_terminal() -> bool:
    """Whether stderr (where the progress bar and the log lines go) is an interactive terminal."""
    isatty = getattr(sys.stderr, "isatty", None)
    return bool(isatty and isatty())


class LoggingHook(Hook):
    """Scalars every ``log_every`` steps, images every ``image_every``, and the progress.

    Progress (``progress`` true, rank 0): in a terminal one tqdm bar on stderr, with the log
    lines printed above it (``logging_redirect_tqdm``: the "semstereo" logger's console
    handler writes through ``tqdm.write`` while the bar is up, so no line is spliced into the
    bar); elsewhere (CI, a log file, a pipe) no bar, whose carriage-return updates would fill
    the file, and the ``log_every`` lines carry the progress instead: ``step 40/900 (4 %)``
    and the time left at the recent pace. ``bar`` forces either form (None: a bar when stderr
    is a terminal).
    """

    def __init__(
        self,
        logger: RunLogger,
        log_every: int,
        image_every: int,
        image_fn: Callable[[dict, dict], dict[str, np.ndarray]] | None = None,
        progress: bool = True,
        bar: bool | None = None,
    ) -> None:
        self.logger = logger
        self.log_every = max(log_every, 1)
        self.image_every = image_every
        self.image_fn = image_fn
        self.progress = progress
        self.want_bar = bar
        self.bar = None
        self._redirect = contextlib.ExitStack()
        self._total: int | None = None
        self._sums: dict[str, float] = {}
        self._count = 0
        self._terms_count = 0  # steps whose terms are averaged (a skipped NaN step is not)
        self._t0 = time.monotonic()
        self._samples = 0

    def before_train(self, trainer: Trainer) -> None:
        total = trainer.total_steps()
        self._total = total
        want_bar = stderr_is_terminal() if self.want_bar is None else self.want_bar
        if self.progress and trainer.dist.is_main and want_bar:
            self._redirect.enter_context(logging_redirect_tqdm(loggers=[log]))
            self.bar = tqdm(
                total=total, initial=trainer.state.step, desc="train", dynamic_ncols=True
            )
        self._t0 = time.monotonic()
        trainer.keep_outputs = self._wants_images(trainer.state.step + 1)

    def _wants_images(self, step: int) -> bool:
        return self.image_fn is not None and self.image_every > 0 and step % self.image_every == 0

    def after_step(self, trainer: Trainer, terms: dict[str, float]) -> None:
        step = trainer.state.step
        if not terms.get("skipped"):
            for k, v in terms.items():
                self._sums[k] = self._sums.get(k, 0.0) + v
            self._terms_count += 1
        self._count += 1
        cfg = trainer.cfg.train
        self._samples += cfg.batch_size * cfg.accum_steps * trainer.dist.world_size
        if self.bar is not None:
            self.bar.update(1)
            self.bar.set_postfix(loss=f"{terms.get('total', float('nan')):.3f}", refresh=False)
        if step % self.log_every == 0:
            dt = max(time.monotonic() - self._t0, 1e-9)
            means = {k: v / self._terms_count for k, v in self._sums.items()}
            scalars = {f"train/{k}": v for k, v in means.items() if k not in ("lr", "skipped")}
            scalars["train/lr"] = terms["lr"]
            scalars["train/samples_per_s"] = self._samples / dt
            scalars["train/s_per_step"] = dt / self._count
            self.logger.scalars(scalars, step)
            shown = " ".join(f"{k}={v:.4f}" for k, v in means.items() if k not in ("lr", "skipped"))
            log.info(
                "step %s epoch %d lr %.3g %s (%.2f s/step, %.1f samples/s%s)",
                self._of_total(step), trainer.epoch, terms["lr"], shown, dt / self._count,
                self._samples / dt, self._time_left(step, dt / self._count),
            )  # fmt: skip
            self._sums, self._count, self._samples, self._t0 = {}, 0, 0, time.monotonic()
            self._terms_count = 0
        if trainer.keep_outputs and trainer.last_batch is not None and self.image_fn is not None:
            for tag, rgb in self.image_fn(trainer.last_batch, trainer.last_outputs).items():
                self.logger.image(f"train/{tag}", rgb, step)
            trainer.last_batch = trainer.last_outputs = None
        trainer.keep_outputs = self._wants_images(step + 1)

    def _of_total(self, step: int) -> str:
        """``40/900 (4 %)``, or ``40`` without a step limit."""
        if not self._total:
            return str(step)
        return f"{step}/{self._total} ({100 * step // self._total} %)"

    def _time_left(self, step: int, seconds_per_step: float) -> str:
        """``, 28.3 min left`` at ``seconds_per_step``; empty without a step limit."""
        if not self._total or step >= self._total:
            return ""
        return f", {(self._total - step) * seconds_per_step / 60:.1f} min left"

    def after_train(self, trainer: Trainer) -> None:
        self.close()
        self.logger.flush()

    def close(self) -> None:
        """Close the bar and give the console its own log handler back."""
        if self.bar is not None:
            self.bar.close()
            self.bar = None
        self._redirect.close()


class EvalHook(Hook):
    """Evaluates every ``every`` steps (0: each epoch end) and at the end of training.

    ``evaluate_fn(model, step) -> {dataset name: metrics dict}`` runs on every rank (each
    evaluates its share); the metrics are logged as ``val/<dataset>/<metric>`` and the
    configured best metric is tracked in the train state.
    """

    def __init__(
        self,
        evaluate_fn: Callable[[torch.nn.Module, int], dict[str, dict]],
        every: int,
        logger: RunLogger,
        best_metric: str = "",
        best_mode: str = "min",
        on_best: Callable[[Trainer, float], None] | None = None,
    ) -> None:
        self.evaluate_fn = evaluate_fn
        self.every = every
        self.logger = logger
        self.best_metric = best_metric
        self.best_mode = best_mode
        self.on_best = on_best
        self._last_step = -1
        self.history: list[dict] = []  # flattened scalars of every evaluation
        self.last_results: dict[str, dict] = {}  # {dataset: metrics dict} of the latest one

    def _run(self, trainer: Trainer) -> None:
        step = trainer.state.step
        if step == self._last_step:
            return
        self._last_step = step
        results = self.evaluate_fn(trainer.unwrapped, step)
        self.last_results = results
        flat = flatten_metrics(results)
        self.logger.scalars(flat, step)
        self.logger.flush()
        trainer.state.last_metrics = flat
        self.history.append({"step": step, **flat})
        if flat:
            shown = ", ".join(f"{k}={v:.4g}" for k, v in flat.items() if k.count("/") == 2)
            log.info("eval at step %d: %s", step, shown)
        if self.best_metric:
            if self.best_metric not in flat:
                shown = ", ".join(k for k in sorted(flat) if k.count("/") == 2)
                raise ConfigError(
                    f"train.best_metric '{self.best_metric}' is not among the evaluation "
                    f"metrics: {shown or '(none: no data.val sets)'}"
                )
            value = flat[self.best_metric]
            if is_better(value, trainer.state.best_value, self.best_mode):
                trainer.state.best_value = value
                trainer.state.best_step = step
                if self.on_best is not None:
                    self.on_best(trainer, value)

    def after_step(self, trainer: Trainer, terms: dict[str, float]) -> None:
        if self.every > 0 and trainer.state.step % self.every == 0:
            self._run(trainer)

    def after_epoch(self, trainer: Trainer) -> None:
        if self.every == 0:
            self._run(trainer)

    def after_train(self, trainer: Trainer) -> None:
        self._run(trainer)


def flatten_metrics(results: dict[str, dict]) -> dict[str, float]:
    """{dataset: metrics.json dict} -> {"val/<dataset>/<metric>": value} for the scalars.

    Top-level disparity metrics become ``val/<ds>/epe``; sub-blocks such as ``noc`` become
    ``val/<ds>/noc/d1``; segmentation ``val/<ds>/miou``; per-class EPE
    ``val/<ds>/class/<name>/epe``.
    """

    def number(v) -> bool:
        return isinstance(v, (int, float)) and not isinstance(v, bool)

    flat: dict[str, float] = {}
    for name, m in results.items():
        for k, v in (m.get("disparity") or {}).items():
            if number(v) and k != "pixels":
                flat[f"val/{name}/{k}"] = float(v)
            elif isinstance(v, dict):
                for k2, v2 in v.items():
                    if number(v2) and k2 != "pixels":
                        flat[f"val/{name}/{k}/{k2}"] = float(v2)
        sem = m.get("semantic") or {}
        for k in ("miou", "macc"):
            if number(sem.get(k)):
                flat[f"val/{name}/{k}"] = float(sem[k])
        for cls, row in (m.get("per_class") or {}).items():
            if isinstance(row, dict) and number(row.get("epe")):
                flat[f"val/{name}/class/{cls}/epe"] = float(row["epe"])
    return flat


class CheckpointHook(Hook):
    """Writes ``checkpoints/step_*.pt`` every ``every`` steps and at the end (rank 0 only)."""

    def __init__(self, manager: CheckpointManager, every: int, enabled: bool = True) -> None:
        self.manager = manager
        self.every = every
        self.enabled = enabled
        self._last_saved = -1

    def full_checkpoint(self, trainer: Trainer) -> dict:
        return make_checkpoint(
            trainer.unwrapped.state_dict(), to_dict(trainer.cfg), **trainer.checkpoint_state()
        )

    def save(self, trainer: Trainer) -> None:
        if not self.enabled or trainer.state.step == self._last_saved:
            return
        path = self.manager.save(trainer.state.step, self.full_checkpoint(trainer))
        self._last_saved = trainer.state.step
        log.info("checkpoint %s", path)

    def save_best(self, trainer: Trainer, value: float) -> None:
        if self.enabled:
            ckpt = self.full_checkpoint(trainer)
            ckpt["best"] = {"metric": trainer.cfg.train.best_metric, "value": value}
            self.manager.save_best(ckpt)
            log.info("new best %s = %.4g at step %d", trainer.cfg.train.best_metric, value,
                     trainer.state.step)  # fmt: skip

    def after_step(self, trainer: Trainer, terms: dict[str, float]) -> None:
        if self.every > 0 and trainer.state.step % self.every == 0:
            self.save(trainer)

    def after_train(self, trainer: Trainer) -> None:
        self.save(trainer)
