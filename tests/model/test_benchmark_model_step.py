"""`benchmarks/model_step.py --smoke-test` runs and prints its table (timings are never asserted)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

from bench import benchmark

ROOT = Path(__file__).resolve().parents[2]


def test_model_step_benchmark_smoke_test() -> None:
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    result = subprocess.run([sys.executable, str(ROOT / "benchmarks" / "model_step.py"), "--smoke-test",
                             "--precisions", "fp32", "bf16"],
                            cwd=ROOT, env=env, capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr
    lines = result.stdout.splitlines()
    assert lines[0].startswith("precision auto -> ")
    assert "RANDOM backbone weights" in lines[1]
    assert lines[2].startswith("GEMM peak (same run): fp32 ") and ", bf16 " in lines[2]
    rows = [line.split() for line in lines[5:]]
    assert [(r[0], r[2], r[3]) for r in rows] == [("tiny", p, m) for p in ("fp32", "bf16") for m in ("full", "suffix")]
    assert all(len(r) == 9 and all(float(v) > 0 for v in r[4:]) for r in rows)
    full, suffix = rows[0], rows[1]
    assert float(suffix[6]) < float(full[6])  # the suffix skips the blocks before the first adapter


def test_the_flop_count_of_a_linear_layer_and_a_matmul_is_two_per_multiply_add() -> None:
    count_flops = benchmark("_peak").count_flops
    import torch

    layer = torch.nn.Linear(48, 20, bias=False)
    x = torch.rand(7, 48)
    assert count_flops(lambda: layer(x)) == 2 * 7 * 48 * 20
    a, b = torch.rand(5, 6), torch.rand(6, 9)
    assert count_flops(lambda: a @ b) == 2 * 5 * 6 * 9
