"""One network shared by a replica's requests and streams: calls from their threads run one at a time, in batches.

Each `WS /v1/stream` session pushes its frames from a worker thread of its own, and each `/v1/pose` request its
windows from another: this is the replica's one batcher. Left alone, N sessions run N
model calls at once, each on torch's whole thread pool, and oversubscribe the replica's cores.
`SharedNetwork` puts every call on one queue that
one model thread drains: the calls waiting when it looks are grouped by kind (`prefix`, `suffix`, the whole
network) and input shape, concatenated along the batch axis, run as one call and split back to their callers.
A lone stream is never delayed (nothing waits for a batch to fill); under load each call carries the frames of
every session that arrived while the previous one ran. Rows of a batch do not interact (eval mode: no batch
statistics), so a caller gets what its own call would give, to float rounding.

Written here rather than with `@serve.batch`: that batches coroutines on the replica's event loop, while a
session's `OnlineSession.push` is synchronous code running in a thread (the same code evaluates online in
process), which this queue serves without making it async.

Every torch operation of the replica runs on the model thread: the model is loaded there, and a session hands
over its window's per-frame tokens for the model thread to join (`talon.inference.join_tokens`). torch's
OpenMP gives each thread that runs a parallel operation a team of worker threads of its own, kept for that
thread's life. With more of them than cores, libgomp stops spinning between parallel regions, so every region
after an idle moment waits for its workers to wake (docs/results.md, "Measurements behind defaults").
"""

from __future__ import annotations

import queue
import statistics
import threading
import time
from collections import deque
from collections.abc import Callable, Iterator
from concurrent.futures import Future
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from talon.inference import ModelOutput, Network, PoseEstimator, Tokens, join_tokens

MAX_ROWS = 16  # rows (windows) of one kind and shape run together at most (bounds a pass's memory and latency)
PASS_HISTORY = 1000  # recent passes of each kind whose seconds `pass_ms` summarises


@dataclass(frozen=True)
class _Call:
    kind: str  # "prefix", "suffix" or "network"
    x: Any  # np.ndarray (prefix, network) or `talon.inference.Tokens` (suffix), batch axis first
    result: Future


def _concat(parts: list[Any]) -> Any:
    return torch.cat(parts) if isinstance(parts[0], torch.Tensor) else np.concatenate(parts)


def _chunks(calls: list[tuple[_Call, Any]], max_rows: int) -> Iterator[list[tuple[_Call, Any]]]:
    """`calls` in order, in runs of at most `max_rows` input rows; a call with more rows runs alone."""
    chunk: list[tuple[_Call, Any]] = []
    rows = 0
    for call, x in calls:
        if chunk and rows + len(x) > max_rows:
            yield chunk
            chunk, rows = [], 0
        chunk.append((call, x))
        rows += len(x)
    if chunk:
        yield chunk


def _split(out: torch.Tensor | ModelOutput, sizes: list[int]) -> list[Any]:
    """One batched result back into per-call results of `sizes` rows."""
    bounds = np.cumsum([0, *sizes])
    if isinstance(out, torch.Tensor):
        return [out[a:b] for a, b in zip(bounds[:-1], bounds[1:], strict=True)]
    return [ModelOutput(coords=out.coords[a:b], confidence=out.confidence[a:b])
            for a, b in zip(bounds[:-1], bounds[1:], strict=True)]


class SharedNetwork:
    """A `talon.inference.SplitNetwork` (or a plain `Network`: `splits` says which) whose calls, from any thread,
    run on one model thread, batched with the calls of the same kind and shape that are waiting, up to `max_rows`
    rows (a `/v1/pose` request's windows, a stream's one window) per pass. `load()` runs
    first, on the model thread; what it raises, the constructor raises. `estimator` is the loaded estimator with
    its calls on the model thread."""

    def __init__(self, load: Callable[[], PoseEstimator], max_rows: int = MAX_ROWS) -> None:
        self.max_rows = max_rows
        self.calls: queue.Queue[_Call] = queue.Queue()
        self.batches = 0  # model calls run, and the caller calls they served (the batching ratio)
        self.served = 0
        self.pass_seconds: dict[str, deque[float]] = {}  # kind -> seconds of its recent passes on the model thread
        ready: Future[None] = Future()
        self._thread = threading.Thread(target=self._serve, args=(load, ready), name="talon-shared-network",
                                        daemon=True)
        self._thread.start()
        ready.result()

    def _load(self, load: Callable[[], PoseEstimator]) -> None:
        bare = load()
        self.network: Network = bare.network
        self.backend, self.precision, self.splits = self.network.backend, self.network.precision, self.network.splits
        self.estimator = PoseEstimator(self, bare.cfg, bare.keypoints)

    def __call__(self, x: np.ndarray) -> ModelOutput:
        return self._submit("network", x)

    def prefix(self, x: np.ndarray) -> torch.Tensor:
        return self._submit("prefix", x)

    def suffix(self, tokens: Tokens) -> ModelOutput:
        return self._submit("suffix", tokens)

    def _submit(self, kind: str, x: Any) -> Any:
        call = _Call(kind, x, Future())
        self.calls.put(call)
        return call.result.result()

    def _serve(self, load: Callable[[], PoseEstimator], ready: Future[None]) -> None:
        """The model thread: load (a failed load ends the thread, and the constructor raises its error), then block
        for one call, take every call waiting behind it, run them in groups (a suffix call's frames joined here
        first)."""
        try:
            self._load(load)
        except BaseException as err:  # noqa: BLE001 - the constructor raises it
            ready.set_exception(err)
            return
        ready.set_result(None)
        while True:
            waiting = [self.calls.get()]
            while True:
                try:
                    waiting.append(self.calls.get_nowait())
                except queue.Empty:
                    break
            groups: dict[tuple, list[tuple[_Call, Any]]] = {}
            for call in waiting:
                try:
                    x = join_tokens(call.x) if call.kind == "suffix" else call.x
                    key = (call.kind, tuple(x.shape[1:]))
                except Exception as err:  # noqa: BLE001 - not an input of the network: its caller's error
                    call.result.set_exception(err)
                    continue
                groups.setdefault(key, []).append((call, x))
            for (kind, _), calls in groups.items():
                for chunk in _chunks(calls, self.max_rows):
                    self._run(kind, chunk)

    def _run(self, kind: str, calls: list[tuple[_Call, Any]]) -> None:
        """One batched pass over `(call, its input)` pairs; whatever it raises goes to its callers, and the model
        thread serves on."""
        try:  # prefix and suffix come only from callers that saw `splits`; another backend raises AttributeError
            fn: Callable[[Any], Any] = self.network if kind == "network" else getattr(self.network, kind)
            batch = _concat([x for _, x in calls])
            start = time.perf_counter()
            out = fn(batch)
            seconds = time.perf_counter() - start
            parts = _split(out, [len(x) for _, x in calls])
        except Exception as err:  # noqa: BLE001 - the error belongs to the callers, not to the model thread
            for call, _ in calls:
                call.result.set_exception(err)
            return
        self.batches += 1
        self.served += len(calls)
        self.pass_seconds.setdefault(kind, deque(maxlen=PASS_HISTORY)).append(seconds)
        for (call, _), part in zip(calls, parts, strict=True):
            call.result.set_result(part)

    def pass_ms(self) -> dict[str, float]:
        """Median milliseconds of the recent passes of each kind, the network's own time without the queue: what a
        caller's stage took beyond it is the hand-off to and from the model thread (with the join of a suffix
        call's frames, microseconds), or waiting behind other passes."""
        recent = list(self.pass_seconds.items())  # one copy: the model thread may add a kind meanwhile
        return {kind: 1000.0 * statistics.median(list(times)) for kind, times in recent if times}
