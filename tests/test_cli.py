"""`talon`'s table of verbs: every verb answers `--help`, `talon --help` lists exactly the table, and the README
names each verb as `talon <verb>`."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from talon.cli.main import VERBS, build_parser, main

README = Path(__file__).resolve().parents[1] / "README.md"
NAMES = [verb.name for verb in VERBS]


def help_text(argv: list[str], capsys) -> str:
    with pytest.raises(SystemExit) as stop:
        main(argv)
    assert stop.value.code == 0
    return capsys.readouterr().out


@pytest.mark.parametrize("verb", NAMES)
def test_every_verb_answers_help(verb, capsys):
    assert help_text([verb, "--help"], capsys).startswith(f"usage: talon {verb} ")


def test_talon_help_lists_the_table_in_its_order(capsys):
    text = help_text(["--help"], capsys)
    listed = re.findall(r"^    (\w+)\s", text, re.MULTILINE)
    assert listed == NAMES
    assert all(verb.help.split(" (")[0] in " ".join(text.split()) for verb in VERBS)


def test_the_parser_has_the_table_and_each_verb_runs_its_handler():
    choices = next(a for a in build_parser()._actions if a.dest == "command").choices
    assert list(choices) == NAMES and len(set(NAMES)) == len(NAMES)
    args = build_parser().parse_args(["params", "--config", "tiny_cpu"])
    assert args.verb.name == "params" and args.verb.resolve(args.verb.handler).__name__ == "_params"


def test_the_readme_names_every_verb():
    text = README.read_text()
    missing = [name for name in NAMES if not re.search(rf"\btalon {name}\b", text)]
    assert missing == []
