"""Errors about what a user gave (a file, a flag, a setting), and how the command lines report them.

Every such error of the project derives from `InputError`, and its message names the input. The command lines
print it as `prog: error: <message>` with exit status 2; any other exception is a bug of the project or of a
library, and surfaces with its traceback.
"""

from __future__ import annotations

import sys
from collections.abc import Callable


class InputError(ValueError):
    """Something the user gave is missing, malformed or out of range; the message names it."""


def reporting_input_errors(prog: str, run: Callable[[], int]) -> int:
    """`run()`, with an `InputError` (or a missing file) shown as one line `prog: error: ...` and exit status 2."""
    try:
        return run()
    except (InputError, FileNotFoundError) as err:
        message = " ".join(line.strip() for line in str(err).splitlines() if line.strip())  # one line, always
        print(f"{prog}: error: {message}", file=sys.stderr)
        return 2
