"""The training progress of LoggingHook: a tqdm bar with the log lines above it in a terminal,
periodic plain lines without carriage returns elsewhere."""

from __future__ import annotations

import io
import logging
import re
import sys
from types import SimpleNamespace

import pytest
from tqdm import tqdm

from semstereo.engine.hooks import LoggingHook, RunLogger, setup_text_log, stderr_is_terminal

LINE = re.compile(r"^\d{4}-\d\d-\d\d \d\d:\d\d:\d\d INFO step ")


def fake_trainer(total: int) -> SimpleNamespace:
    """The parts of a Trainer that LoggingHook reads: 1 batch of 2 per step, 2 steps an epoch."""
    trainer = SimpleNamespace(
        state=SimpleNamespace(step=0),
        dist=SimpleNamespace(is_main=True, world_size=1),
        cfg=SimpleNamespace(train=SimpleNamespace(batch_size=2, accum_steps=1)),
        keep_outputs=False,
        last_batch=None,
        last_outputs=None,
        total_steps=lambda: total,
    )
    trainer.epoch = 0
    return trainer


def train(hook: LoggingHook, steps: int) -> None:
    trainer = fake_trainer(steps)
    hook.before_train(trainer)
    for _ in range(steps):
        trainer.state.step += 1
        trainer.epoch = trainer.state.step // 2
        hook.after_step(trainer, {"lr": 1e-3, "total": 2.0, "disp/disp1": 1.5})
    hook.after_train(trainer)


@pytest.fixture
def console(tmp_path):
    """The "semstereo" logger writing to stderr, as setup_text_log sets it; call it in the
    test itself, where sys.stderr is the one capsys reads."""

    def make() -> RunLogger:
        setup_text_log(None, is_main=True)
        return RunLogger(tmp_path, enabled=False)

    yield make
    logger = logging.getLogger("semstereo")
    for handler in list(logger.handlers):
        logger.removeHandler(handler)


def test_off_a_terminal_progress_is_periodic_plain_lines(console, capsys):
    train(LoggingHook(console(), log_every=2, image_every=0, progress=True, bar=False), steps=4)
    err = capsys.readouterr().err
    assert "\r" not in err and "train:" not in err  # no bar, no carriage-return updates
    lines = err.splitlines()
    assert len(lines) == 2 and all(LINE.match(line) for line in lines)
    # the step of the total, the epoch, the mean loss terms, and the time left at the pace
    assert re.search(r"INFO step 2/4 \(50 %\) epoch 1 lr 0\.001 total=2\.0000 "
                     r"disp/disp1=1\.5000 \(\d+\.\d\d s/step, .* samples/s, \d+\.\d min left\)$",
                     lines[0])  # fmt: skip
    assert re.search(r"INFO step 4/4 \(100 %\) epoch 2 .* samples/s\)$", lines[1])


def test_in_a_terminal_log_lines_go_above_the_bar_and_the_console_handler_comes_back(
    console, capsys
):
    logger = console()
    handlers = list(logging.getLogger("semstereo").handlers)
    train(LoggingHook(logger, log_every=2, image_every=0, progress=True, bar=True), steps=4)
    err = capsys.readouterr().err
    assert "train:" in err and "4/4" in err  # the bar was drawn and finished
    logged = [line for line in err.split("\n") if " INFO step " in line]
    assert len(logged) == 2
    for line in logged:  # a log line starts its own line: the bar was cleared before it
        assert LINE.match(line.rsplit("\r", 1)[-1]), repr(line)
    assert logging.getLogger("semstereo").handlers == handlers


def test_without_a_bar_the_same_lines_are_spliced_into_it(console, capsys):
    """The check above can fail: a bar drawn beside the plain console handler (no redirect)
    leaves a log line on the bar's line."""
    console()
    bar = tqdm(total=4, desc="train")
    bar.update(1)
    logging.getLogger("semstereo").info("step 1/4")
    bar.close()
    err = capsys.readouterr().err
    line = next(line for line in err.split("\n") if "INFO step" in line)
    assert not LINE.match(line.rsplit("\r", 1)[-1])


def test_the_bar_is_only_for_a_terminal(monkeypatch):
    monkeypatch.setattr(sys, "stderr", io.StringIO())
    assert not stderr_is_terminal()

    class Terminal(io.StringIO):
        def isatty(self) -> bool:
            return True

    monkeypatch.setattr(sys, "stderr", Terminal())
    assert stderr_is_terminal()
