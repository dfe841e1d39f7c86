"""Every benchmark script runs its `--smoke-test` path to the end, so none of them rots; the FLOP count and the
timing rule that the scripts' figures rest on give their closed-form values."""

import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from bench import benchmark

REPO = Path(__file__).resolve().parents[1]
# model_step.py and synth_speed.py have tests of their own output next to their subjects' tests; gpu_check.py
# has its own below, whose serve section runs serve_load.py's `serve_presets` (all of that script but its
# argument parsing) on a Ray and Serve of its own, as serve_load.py does.
DEDICATED = {"model_step.py", "synth_speed.py", "gpu_check.py", "serve_load.py"}
# `_*.py` are helpers the scripts import (`_timing.py`), not scripts.
SCRIPTS = sorted(p for p in (REPO / "benchmarks").glob("*.py")
                 if p.name not in DEDICATED and not p.name.startswith("_"))
# These join the session's Ray. The Serve benchmarks start their own instead: a Serve controller is one per
# cluster, and the serve tests' controller, still shutting down on a loaded machine, refused their deployment
# ("Prefix / is being used by application 'talon'") once in CI.
RAY_SCRIPTS = {"data_pipeline.py", "train_step.py"}


@pytest.mark.parametrize("script", SCRIPTS, ids=lambda p: p.name)
def test_benchmark_smoke_test_runs_to_the_end(script, request):
    env = {k: v for k, v in os.environ.items() if k != "RAY_ADDRESS"}
    if script.name in RAY_SCRIPTS:
        env["RAY_ADDRESS"] = request.getfixturevalue("ray_head").address  # join the session's Ray
    done = subprocess.run([sys.executable, str(script), "--smoke-test"], capture_output=True, text=True,
                          timeout=600, cwd=REPO, env=env)
    assert done.returncode == 0, done.stderr[-3000:]


def test_count_flops_gives_two_per_multiply_add_of_a_gemm_and_a_convolution_and_three_times_it_with_backward():
    peak = benchmark("_peak")
    a, b = torch.randn(3, 5, requires_grad=True), torch.randn(5, 7, requires_grad=True)
    assert peak.count_flops(lambda: torch.mm(a, b)) == 2 * 3 * 5 * 7
    # backward: one GEMM of the same size for each operand's gradient
    assert peak.count_flops(lambda: torch.mm(a, b).sum().backward()) == 3 * 2 * 3 * 5 * 7
    conv, x = torch.nn.Conv2d(4, 6, 3, padding=1), torch.randn(2, 4, 8, 8)
    # (B, C_out, H, W) outputs of C_in x 3 x 3 multiply-adds each; the bias is not counted
    assert peak.count_flops(lambda: conv(x)) == 2 * (2 * 6 * 8 * 8) * (4 * 3 * 3)


def test_the_gemm_peak_stops_at_its_largest_size():
    rate, n = benchmark("_peak").gemm_peak("fp32", repeats=1, max_n=256)
    assert n == 256 and rate > 0


def test_medians_in_turns_calls_each_function_warmup_plus_repeats_times_in_turn():
    calls: list[str] = []
    medians = benchmark("_timing").medians_in_turns(
        {"a": lambda: calls.append("a"), "b": lambda: calls.append("b")}, repeats=3, warmup=2, pause=0.0)
    assert calls == ["a", "b"] * 5 and set(medians) == {"a", "b"}


def test_the_gpu_check_runs_every_section_on_the_cpu_and_writes_its_report(tmp_path):
    """`gpu_check.py OUT --device cpu --smoke-test` (the device machine runs it without the two flags): every
    section succeeds on its own Ray, and the JSON holds each section's figures (values, never timings, asserted)."""
    import json

    env = {k: v for k, v in os.environ.items() if k != "RAY_ADDRESS"}
    done = subprocess.run([sys.executable, str(REPO / "benchmarks" / "gpu_check.py"), str(tmp_path), "--device", "cpu",
                           "--smoke-test"], capture_output=True, text=True, timeout=600, cwd=REPO, env=env)
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
    report = json.loads((tmp_path / "gpu_check.json").read_text())
    assert {k: report[k]["ok"] for k in ("model", "sdpa", "train", "serve")} == dict.fromkeys(
        ("model", "sdpa", "train", "serve"), True)
    (row,) = report["model"]["result"]
    # `auto` on this CPU, from torch's own CPUID readings: bf16 with AMX or AVX-512 BF16, else fp32
    native_bf16 = torch.cpu._is_amx_tile_supported() or torch.cpu._is_avx512_bf16_supported()
    assert (row["backbone"], row["L"], row["compile"], row["precision"]) == (
        "tiny", 2, False, "bf16" if native_bf16 else "fp32")
    assert row["forward_s_per_clip"] > 0 and row["fwd_bwd_s_per_clip"] > 0
    assert report["sdpa"]["result"]["runs"] in ("FLASH_ATTENTION", "EFFICIENT_ATTENTION", "MATH")
    train = report["train"]["result"]
    assert train["steps_per_s"] > 0 and 0 <= train["data_wait_frac"] <= 1
    serve = report["serve"]["result"]
    assert serve["errors"] == 0 and serve["ratio"] > 0
    assert (tmp_path / "gpu_check.md").read_text().startswith("# GPU check: CPU")
