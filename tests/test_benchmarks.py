"""Every benchmark script runs its `--smoke-test` path and prints figures, so none of them rots."""

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
# model_step.py and synth_speed.py have tests of their own output next to their subjects' tests.
DEDICATED = {"model_step.py", "synth_speed.py"}
# `_*.py` are helpers the scripts import (`_timing.py`), not scripts.
SCRIPTS = sorted(p for p in (REPO / "benchmarks").glob("*.py")
                 if p.name not in DEDICATED and not p.name.startswith("_"))
# These join the session's Ray. The Serve benchmarks start their own instead: a Serve controller is one per
# cluster, and the serve tests' controller, still shutting down on a loaded machine, refused their deployment
# ("Prefix / is being used by application 'talon'") once in CI.
RAY_SCRIPTS = {"data_pipeline.py", "train_throughput.py"}


@pytest.mark.parametrize("script", SCRIPTS, ids=lambda p: p.name)
def test_benchmark_smoke_test_prints_figures(script, request):
    env = {k: v for k, v in os.environ.items() if k != "RAY_ADDRESS"}
    if script.name in RAY_SCRIPTS:
        env["RAY_ADDRESS"] = request.getfixturevalue("ray_head").address  # join the session's Ray
    done = subprocess.run([sys.executable, str(script), "--smoke-test"], capture_output=True, text=True,
                          timeout=600, cwd=REPO, env=env)
    assert done.returncode == 0, done.stderr[-3000:]
    assert re.search(r"\d+\.\d+", done.stdout), done.stdout
