"""One network shared by a replica's requests and streams: calls from their threads run one at a time, in batches.

Each `WS /v1/stream` session pushes its frames from a worker thread of its own (and `/v1/pose` runs its batches
in another). Left alone, N sessions run N
model calls at once, each on torch's whole thread pool, and oversubscribe the replica's cores (four 10 fps
streams on 2 cores took 9.4x the in-process time per frame). `SharedNetwork` puts every call on one queue that
one model thread drains: the calls waiting when it looks are grouped by kind (`prefix`, `suffix`, the whole
network) and input shape, concatenated along the batch axis, run as one call and split back to their callers.
A lone stream is never delayed (nothing waits for a batch to fill); under load each call carries the frames of
every session that arrived while the previous one ran. Rows of a batch do not interact (eval mode: no batch
statistics), so a caller gets what its own call would give, to float rounding.

Written here rather than with `@serve.batch`: that batches coroutines on the replica's event loop, while a
session's `OnlineSession.push` is synchronous code running in a thread (the same code evaluates online in
process), which this queue serves without making it async.
"""

from __future__ import annotations

import queue
import statistics
import threading
import time
from collections import deque
from collections.abc import Callable
from concurrent.futures import Future
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from talon.inference import ModelOutput, Network

MAX_BATCH = 16  # calls of one kind and shape run together at most (bounds one call's memory and latency)
PASS_HISTORY = 1000  # recent passes of each kind whose seconds `pass_ms` summarises


@dataclass(frozen=True)
class _Call:
    kind: str  # "prefix", "suffix" or "network"
    x: Any  # np.ndarray (prefix, network) or torch.Tensor (suffix), batch axis first
    result: Future


def _concat(parts: list[Any]) -> Any:
    return torch.cat(parts) if isinstance(parts[0], torch.Tensor) else np.concatenate(parts)


def _split(out: torch.Tensor | ModelOutput, sizes: list[int]) -> list[Any]:
    """One batched result back into per-call results of `sizes` rows."""
    bounds = np.cumsum([0, *sizes])
    if isinstance(out, torch.Tensor):
        return [out[a:b] for a, b in zip(bounds[:-1], bounds[1:], strict=True)]
    return [ModelOutput(coords=out.coords[a:b], confidence=out.confidence[a:b])
            for a, b in zip(bounds[:-1], bounds[1:], strict=True)]


class SharedNetwork:
    """A `talon.inference.SplitNetwork` (or a plain `Network`: `splits` says which) whose calls, from any thread,
    run on one model thread, batched with the calls of the same kind and shape that are waiting."""

    def __init__(self, network: Network, max_batch: int = MAX_BATCH) -> None:
        self.network, self.max_batch = network, max_batch
        self.backend, self.precision, self.splits = network.backend, network.precision, network.splits
        self.calls: queue.Queue[_Call] = queue.Queue()
        self.batches = 0  # model calls run, and the caller calls they served (the batching ratio)
        self.served = 0
        self.pass_seconds: dict[str, deque[float]] = {}  # kind -> seconds of its recent passes on the model thread
        self._thread = threading.Thread(target=self._serve, name="talon-shared-network", daemon=True)
        self._thread.start()

    def __call__(self, x: np.ndarray) -> ModelOutput:
        return self._submit("network", x)

    def prefix(self, x: np.ndarray) -> torch.Tensor:
        return self._submit("prefix", x)

    def suffix(self, tokens: torch.Tensor) -> ModelOutput:
        return self._submit("suffix", tokens)

    def _submit(self, kind: str, x: Any) -> Any:
        call = _Call(kind, x, Future())
        self.calls.put(call)
        return call.result.result()

    def _serve(self) -> None:
        """The model thread: block for one call, take every call waiting behind it, run them in groups."""
        while True:
            waiting = [self.calls.get()]
            while True:
                try:
                    waiting.append(self.calls.get_nowait())
                except queue.Empty:
                    break
            groups: dict[tuple, list[_Call]] = {}
            for call in waiting:
                groups.setdefault((call.kind, tuple(call.x.shape[1:])), []).append(call)
            for (kind, _), calls in groups.items():
                for start in range(0, len(calls), self.max_batch):
                    self._run(kind, calls[start:start + self.max_batch])

    def _run(self, kind: str, calls: list[_Call]) -> None:
        """One batched pass; whatever it raises goes to its callers, and the model thread serves on."""
        try:  # prefix and suffix come only from callers that saw `splits`; another backend raises AttributeError
            fn: Callable[[Any], Any] = self.network if kind == "network" else getattr(self.network, kind)
            x = _concat([c.x for c in calls])
            start = time.perf_counter()
            out = fn(x)
            seconds = time.perf_counter() - start
            parts = _split(out, [len(c.x) for c in calls])
        except Exception as err:  # noqa: BLE001 - the error belongs to the callers, not to the model thread
            for call in calls:
                call.result.set_exception(err)
            return
        self.batches += 1
        self.served += len(calls)
        self.pass_seconds.setdefault(kind, deque(maxlen=PASS_HISTORY)).append(seconds)
        for call, part in zip(calls, parts, strict=True):
            call.result.set_result(part)

    def pass_ms(self) -> dict[str, float]:
        """Median milliseconds of the recent passes of each kind, the network's own time without the queue: what a
        caller's stage took beyond it is the hand-off to and from the model thread, or waiting behind other passes."""
        recent = list(self.pass_seconds.items())  # one copy: the model thread may add a kind meanwhile
        return {kind: 1000.0 * statistics.median(list(times)) for kind, times in recent if times}
