"""Every command has --help; the entry points exist."""

import subprocess
import sys

import pytest

import semstereo.cli as cli
from semstereo.cli import build_parser, main

COMMANDS = [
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
]


def test_every_command_is_known():
    # the parser tree, the command table and semstereo/commands/<name>.py agree
    assert sorted(cli.COMMANDS) == sorted(COMMANDS)
    subparsers = next(a for a in build_parser()._actions if a.dest == "command")
    assert sorted(subparsers.choices) == sorted(COMMANDS)
    for command in COMMANDS:
        assert callable(cli._resolve(command)), command


@pytest.mark.parametrize("command", COMMANDS)
def test_help(command, capsys):
    with pytest.raises(SystemExit) as e:
        main([command, "--help"])
    assert e.value.code == 0
    assert f"usage: semstereo {command}" in capsys.readouterr().out


def test_python_dash_m_entry_point():
    out = subprocess.run(
        [sys.executable, "-m", "semstereo", "--help"], capture_output=True, text=True, check=True
    )
    for command in COMMANDS:
        assert command in out.stdout


def test_parser_builds_without_heavy_imports():
    # --help must be instant: building the parser must not import torch-heavy modules
    code = (
        "import sys; from semstereo.cli import build_parser; build_parser(); "
        "print('semstereo.models' in sys.modules or 'semstereo.engine.trainer' in sys.modules)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"
    assert build_parser().prog == "semstereo"


def test_overrides_may_follow_options_and_need_no_config_for_eval(monkeypatch):
    seen = {}
    monkeypatch.setattr(cli, "_resolve", lambda command: lambda args: seen.update(vars(args)))
    main(["eval", "model.max_disp=64", "--method", "sgbm", "baselines.sgbm.block_size=3"])
    assert seen["config"] is None
    assert seen["overrides"] == ["model.max_disp=64", "baselines.sgbm.block_size=3"]
    with pytest.raises(SystemExit):
        main(["eval", "--method", "sgbm", "--bogus-flag"])
