"""The same-run hardware peak the benchmark scripts compare against (imported, not run): the GEMM rate of a
precision measured on this machine now, and the FLOPs a call does (torch's own FLOP counter), so that a cell
reads as a share of what the machine can do in the precision it ran in."""

from __future__ import annotations

from collections.abc import Callable

import torch
from _timing import median_seconds
from torch.utils.flop_counter import FlopCounterMode

DTYPES = {"fp32": torch.float32, "bf16": torch.bfloat16}


def gemm_peak(precision: str, repeats: int = 3, budget_s: float = 0.5, max_n: int = 4096) -> tuple[float, int]:
    """(FLOP/s, n) of the fastest square `n x n` matmul in `precision` (bf16: bf16 operands, as autocast hands
    them to the GEMM), doubling n from 256 up to `max_n` until one call takes more than `budget_s` (an
    emulated bf16 GEMM is slow); median of `repeats` per size."""
    dtype = DTYPES[precision]
    best, n = (0.0, 0), 256
    generator = torch.Generator().manual_seed(0)
    while n <= max_n:
        a = torch.randn(n, n, generator=generator).to(dtype)
        b = torch.randn(n, n, generator=generator).to(dtype)
        seconds = median_seconds(lambda a=a, b=b: torch.mm(a, b), repeats, 1)
        best = max(best, (2 * n**3 / seconds, n))
        if seconds > budget_s:
            break
        n *= 2
    return best


def count_flops(fn: Callable[[], object]) -> int:
    """The floating-point operations of one call of `fn` (matmuls, convolutions, attention; forward and, when `fn`
    calls it, backward), as torch's FLOP counter sees them: 2 per multiply-add."""
    with FlopCounterMode(display=False) as counter:
        fn()
    return counter.get_total_flops()
