"""Stopping cleanly on SIGTERM (what Kubernetes and `kill` send) as on Ctrl-C.

`stopping_on_signals()` turns SIGTERM in the main thread into a `Stopped` exception, so `finally` blocks and
context managers run (a local Ray head is stopped, temporary files are removed) before the process exits.
`keep_handlers()` protects that handler from `ray.init`, whose core worker installs a native one that dumps a
stack trace ("*** SIGTERM received ...") and kills the process without unwinding. `interruptibly(call)` runs a
call that blocks in Ray (`TorchTrainer.fit`) where those handlers can act on it.
"""

from __future__ import annotations

import signal
import threading
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from types import FrameType
from typing import TypeVar

T = TypeVar("T")
WAIT_SLICE_S = 0.5  # how long the main thread waits at a time, so a signal's handler runs this soon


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


def interruptibly(call: Callable[[], T]) -> T:
    """`call()` in a daemon thread while this thread waits for it in slices, so SIGTERM (`Stopped`) and SIGINT
    (`KeyboardInterrupt`) reach this thread at once.

    A call blocked in `ray.get` never runs Python's signal handlers for it: Ray turns only KeyboardInterrupt into
    an interrupted get and drops any other exception a handler raises (a `talon train` given SIGTERM trained
    on), and Ray Train V2, when it owns the main thread, replaces the SIGINT handler with a graceful abort that
    waits for the workers. Off the main thread Train installs no handler. When this thread is interrupted, the
    exception propagates and the helper is abandoned; the process's exit (Ray's own atexit shutdown) stops the
    Ray work it was waiting for."""
    outcome: dict[str, object] = {}

    def target() -> None:
        try:
            outcome["value"] = call()
        except BaseException as err:  # noqa: BLE001 - handed to the waiting thread, which raises it
            outcome["error"] = err

    helper = threading.Thread(target=target, name="talon-interruptible", daemon=True)
    helper.start()
    while helper.is_alive():
        helper.join(WAIT_SLICE_S)
    if "error" in outcome:
        raise outcome["error"]  # type: ignore[misc]
    return outcome["value"]  # type: ignore[return-value]


def exit_status(stop: BaseException) -> int:
    """The shell's convention for a process stopped by a signal: 128 + the signal's number."""
    return 128 + (stop.signum if isinstance(stop, Stopped) else signal.SIGINT)
