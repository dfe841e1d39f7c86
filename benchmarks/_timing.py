"""The one timing rule of the benchmark scripts (imported, not run): warm-up calls, then the median of repeats."""

from __future__ import annotations

import statistics
import time
from collections.abc import Callable


def median_seconds(fn: Callable[[], object], repeats: int, warmup: int) -> float:
    """Seconds per call of `fn`: `warmup` untimed calls, then the median of `repeats` timed ones."""
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return statistics.median(times)
