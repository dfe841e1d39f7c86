"""The one timing rule of the benchmark scripts (imported, not run): warm-up calls, then the median of repeats."""

from __future__ import annotations

import statistics
import time
from collections.abc import Callable, Mapping


def median_seconds(fn: Callable[[], object], repeats: int, warmup: int) -> float:
    """Seconds per call of `fn`: `warmup` untimed calls, then the median of `repeats` timed ones."""
    return medians_in_turns({"fn": fn}, repeats, warmup, pause=0.0)["fn"]


def medians_in_turns(fns: Mapping[str, Callable[[], object]], repeats: int, warmup: int,
                     pause: float | Mapping[str, float] = 0.2) -> dict[str, float]:
    """Median seconds per call of each of `fns`: `warmup` untimed rounds, then `repeats` timed ones, each round
    one call of every function in turn, so that the machine's drift over the run falls on all of them alike and
    their ratios hold; `pause` seconds before each timed call (or `pause[name]` before `fns[name]`'s), so that the
    previous one's idle threads (onnxruntime's spin, torch's OpenMP) have stopped competing for the cores."""
    pauses = pause if isinstance(pause, Mapping) else dict.fromkeys(fns, pause)
    for _ in range(warmup):
        for fn in fns.values():
            fn()
    times: dict[str, list[float]] = {name: [] for name in fns}
    for _ in range(repeats):
        for name, fn in fns.items():
            if pauses[name]:
                time.sleep(pauses[name])
            start = time.perf_counter()
            fn()
            times[name].append(time.perf_counter() - start)
    return {name: statistics.median(values) for name, values in times.items()}
