"""Stopping cleanly on SIGTERM (what Kubernetes and `kill` send) as on Ctrl-C.

`stopping_on_signals()` turns SIGTERM in the main thread into a `Stopped` exception, so `finally` blocks and
context managers run (a local Ray head is stopped, temporary files are removed) before the process exits.
`keep_handlers()` protects that handler from `ray.init`, whose core worker installs a native one that dumps a
stack trace ("*** SIGTERM received ...") and kills the process without unwinding.
"""

from __future__ import annotations

import signal
from collections.abc import Iterator
from contextlib import contextmanager
from types import FrameType


class Stopped(BaseException):
    """SIGTERM arrived. A BaseException, like KeyboardInterrupt, so that `except Exception` does not swallow it."""

    def __init__(self, signum: int) -> None:
        super().__init__(signal.Signals(signum).name)
        self.signum = signum


def _raise(signum: int, _frame: FrameType | None) -> None:
    raise Stopped(signum)


@contextmanager
def stopping_on_signals() -> Iterator[None]:
    """While inside, SIGTERM raises `Stopped` (SIGINT raises KeyboardInterrupt, as always)."""
    previous = signal.signal(signal.SIGTERM, _raise)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


@contextmanager
def keep_handlers() -> Iterator[None]:
    """Restore this process's SIGTERM and SIGINT handlers after the body (`ray.init`) replaced them."""
    handlers = {s: signal.getsignal(s) for s in (signal.SIGTERM, signal.SIGINT)}
    try:
        yield
    finally:
        for s, handler in handlers.items():
            if handler is not None:
                signal.signal(s, handler)


def exit_status(stop: BaseException) -> int:
    """The shell's convention for a process stopped by a signal: 128 + the signal's number."""
    return 128 + (stop.signum if isinstance(stop, Stopped) else signal.SIGINT)
