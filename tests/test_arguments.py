"""Dotted overrides anywhere among a command's options, in order (talon.cli.arguments)."""

from __future__ import annotations

import argparse
import json

import pytest

from talon.cli.arguments import parse_command_line
from talon.cli.main import main as talon_main
from talon.train.entry import add_arguments as add_train_arguments


def _adapter_params(width: int, bottleneck: int) -> int:
    """One adapter, closed form: down projection, 3x3 spatial conv, temporal conv (k = 3), up projection, alpha."""
    b = bottleneck
    return (width * b + b) + (9 * b * b + b) + (3 * b * b + b) + (b * width + width) + 1


def _params(capsys: pytest.CaptureFixture[str], *argv: str) -> dict[str, dict[str, int]]:
    assert talon_main(["params", *argv]) == 0
    return {row["part"]: row for row in json.loads(capsys.readouterr().out)}


def test_overrides_after_an_option_count_and_keep_their_order(capsys: pytest.CaptureFixture[str]) -> None:
    rows = _params(capsys, "--config", "vitb16_paper", "model.adapter.depth=2", "--json", "model.adapter.bottleneck=64")
    assert rows["adapters"]["trainable"] == 2 * _adapter_params(768, 64)
    rows = _params(capsys, "--config", "vitb16_paper", "model.adapter.depth=2", "--json", "model.adapter.depth=3")
    assert rows["adapters"]["trainable"] == 3 * _adapter_params(768, 128)


def test_an_unknown_option_is_still_refused(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as stop:
        talon_main(["params", "--config", "tiny_cpu", "a.b=1", "--json", "--bogus", "c.d=2"])
    assert stop.value.code == 2
    assert "unrecognized arguments: --bogus c.d=2" in capsys.readouterr().err


def test_the_ray_job_entry_takes_overrides_between_its_options() -> None:
    parser = argparse.ArgumentParser(prog="ray_jobs/train.py")
    add_train_arguments(parser)
    args = parse_command_line(parser, ["optim.epochs=3", "--run-name", "r", "train.seed=4", "--register", "x",
                                       "optim.epochs=5"])
    assert (args.run_name, args.register) == ("r", "x")
    assert args.overrides == ["optim.epochs=3", "train.seed=4", "optim.epochs=5"]
