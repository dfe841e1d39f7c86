"""`benchmarks/model_step.py --smoke-test` runs and prints its table (timings are never asserted)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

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
    rows = [line.split() for line in lines[4:]]
    assert [(r[0], r[2], r[3]) for r in rows] == [("tiny", p, m) for p in ("fp32", "bf16") for m in ("full", "suffix")]
    assert all(float(r[4]) > 0 and float(r[5]) > 0 for r in rows)
