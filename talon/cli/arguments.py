"""Command lines whose dotted `key=value` overrides may stand anywhere among the options, whose errors are one
line, and the argument types they share."""

from __future__ import annotations

import argparse
from collections.abc import Sequence
from typing import NoReturn


class OneLineParser(argparse.ArgumentParser):
    """An `ArgumentParser` (and, through `add_subparsers`, its sub-commands) whose errors are one line,
    `prog: error: message (see prog --help)`, with exit status 2 and no usage block."""

    def error(self, message: str) -> NoReturn:
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def port(text: str) -> int:
    """An argument type: a TCP port number, 1-65535."""
    try:
        value = int(text)
    except ValueError:
        value = 0
    if not 1 <= value <= 65535:
        raise argparse.ArgumentTypeError(f"expected a port number 1-65535, got {text!r}")
    return value


def parse_command_line(parser: argparse.ArgumentParser, argv: Sequence[str] | None = None) -> argparse.Namespace:
    """`parser`'s arguments, where a command with an `overrides` positional (`nargs='*'`) takes its overrides
    before, between and after its options, in the order given: `talon train a=1 --run-name r b=2` gives
    `overrides == ['a=1', 'b=2']`, so a later override of the same key still wins.

    argparse gives such a positional only its first run of values and calls the later ones unrecognized;
    its `parse_intermixed_args` would not, but refuses a parser with sub-commands (`talon`). Anything else
    left over (an unknown option) is the usual "unrecognized arguments" error, exit status 2."""
    args, extra = parser.parse_known_args(argv)
    if extra and isinstance(getattr(args, "overrides", None), list) and not any(a.startswith("-") for a in extra):
        args.overrides = [*args.overrides, *extra]
    elif extra:
        parser.error(f"unrecognized arguments: {' '.join(extra)}")
    return args
