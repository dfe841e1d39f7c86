"""Seconds per clip of the exported network against torch: torch eager bf16 and fp32, onnxruntime fp32 and INT8.

Every cell runs the network object the service itself uses (`talon.inference.TorchNetwork`,
`talon.inference.onnx_backend.OnnxNetwork`) on one float32 clip `(B, T, 3, S, S)`. The backbones have RANDOM weights
(the architecture sets the cost); the INT8 file is calibrated on random clips, which changes its activation ranges,
not its speed. The cells' repeats run in turns (one call of each backend per round), so that the machine's drift
falls on all of them alike. The same run measures the CPU's GEMM peaks (fp32 2048^2, bf16 1024^2; 256^2 in the
smoke test), and each cell is reported against the peak of the precision it computes in (INT8 against fp32's: no
INT8 peak is measured).

    python benchmarks/export_speed.py                     # CPU preset (128 px, T = 4) and ViT-S/16 (512 px, T = 8)
    python benchmarks/export_speed.py --presets tiny --repeats 9
    python benchmarks/export_speed.py --presets vits16 --backends "torch fp32" "onnxruntime fp32" "onnxruntime int8"
    python benchmarks/export_speed.py --presets vits16 --profile   # and where each onnxruntime cell's time goes
    python benchmarks/export_speed.py --smoke-test        # tiny config at 32 px, seconds (profile included)

`--profile` runs each onnxruntime file in a fresh session under onnxruntime's profiler (a warm-up run, then
`--repeats` runs) and prints its kernel seconds per operator type, each the median over the runs (`QLinearConv` is
an INT8 `Conv`, `FusedMatMul` the attention's scaled `Q K^T`): the INT8 speed-up of each kind of product, and the
share of the time that stays in fp32.
"""

from __future__ import annotations

import argparse
import collections
import json
import statistics
import tempfile
from pathlib import Path

import numpy as np
import torch
from _peak import DTYPES
from _timing import median_seconds, medians_in_turns
from torch.utils.flop_counter import FlopCounterMode

from talon.config.schema import TalonConfig, load_config
from talon.data.formats.base import KeypointModel
from talon.export.onnx import export_onnx
from talon.export.quantize import add_int8
from talon.inference import Network, TorchNetwork
from talon.inference.onnx_backend import OnnxNetwork, load_export
from talon.inference.source import ModelSource, random_init_checkpoint
from talon.model.precision import describe
from talon.model.talon import build_model

PRESETS = {"tiny": "tiny_cpu", "vits16": "vits16_paper", "vitb16": "vitb16_paper"}
BACKENDS = ("torch bf16", "torch fp32", "onnxruntime fp32", "onnxruntime int8")
NUM_KEYPOINTS = 11
CALIBRATION_CLIPS = 4


def gemm_peak(dtype: torch.dtype, n: int, repeats: int = 3) -> float:
    """TFLOP/s of an `n x n` matrix product in `dtype` on the CPU (median of `repeats`). For bf16 the better of
    torch's two paths: a product of bf16 tensors, and one of fp32 tensors under bf16 autocast (where bf16 is
    emulated the second is about 10x faster, and it is the one the model's `Linear` layers take)."""
    a, b = torch.rand(n, n, dtype=dtype), torch.rand(n, n, dtype=dtype)
    seconds = median_seconds(lambda: a @ b, repeats, 1)
    if dtype == torch.bfloat16:
        x, y = a.float(), b.float()

        def autocast_product() -> torch.Tensor:
            with torch.autocast("cpu", dtype=torch.bfloat16):
                return torch.nn.functional.linear(x, y)

        seconds = min(seconds, median_seconds(autocast_product, repeats, 1))
    return 2 * n**3 / seconds / 1e12


def forward_flops(cfg: TalonConfig, clip: torch.Tensor) -> int:
    """FLOPs of one forward pass (torch's counter: matrix products and convolutions)."""
    model = build_model(cfg.model, NUM_KEYPOINTS, load_weights=False).eval()
    with torch.no_grad(), FlopCounterMode(display=False) as counter:
        model(clip)
    return counter.get_total_flops()


def networks(cfg: TalonConfig, folder: Path, clip: np.ndarray, threads: int) -> dict[str, Network]:
    """The four backends of one random-weight model: a checkpoint, its export and the export's INT8 file."""
    keypoints = KeypointModel(points=np.random.default_rng(0).normal(size=(NUM_KEYPOINTS, 3)),
                              names=tuple(f"kp{i}" for i in range(NUM_KEYPOINTS)), diameter=1.0)
    checkpoint = random_init_checkpoint(folder / "checkpoint", cfg, keypoints)
    export = folder / "export"
    export.mkdir()
    export_onnx(ModelSource(uri=str(checkpoint), folder=checkpoint, name="bench", version=None), export)
    rng = np.random.default_rng(1)
    calibration = [rng.random(clip.shape, dtype=np.float32) for _ in range(CALIBRATION_CLIPS)]
    add_int8(export, calibration, "random clips (speed only)")
    model = build_model(cfg.model, NUM_KEYPOINTS, load_weights=False)
    return {"torch bf16": TorchNetwork(model, "bf16"), "torch fp32": TorchNetwork(model, "fp32"),
            "onnxruntime fp32": load_export(export, threads=threads)[0],
            "onnxruntime int8": load_export(export, int8=True, threads=threads)[0]}


def kernel_seconds(path: Path, x: np.ndarray, threads: int, repeats: int, top: int = 8
                   ) -> list[tuple[str, float, float]]:
    """`(operator type, seconds per clip, share of the kernels' time)` of the `top` costliest operator types of
    the file at `path` on `x (B, T, 3, S, S)` float32, costliest first: in a fresh session under onnxruntime's
    profiler, one warm-up run (it pays the allocations), then `repeats` runs; each operator type's seconds are
    the median of its per-run sums, divided by B."""
    import onnxruntime as ort

    with tempfile.TemporaryDirectory() as tmp:
        options = ort.SessionOptions()
        options.intra_op_num_threads = threads
        options.enable_profiling = True
        options.profile_file_prefix = str(Path(tmp) / "profile")
        session = ort.InferenceSession(str(path), options, providers=["CPUExecutionProvider"])
        feed = {session.get_inputs()[0].name: np.ascontiguousarray(x, np.float32)}
        for _ in range(1 + repeats):
            session.run(None, feed)
        events = json.loads(Path(session.end_profiling()).read_text())
    # Chrome-trace events: a "Session" event "model_run" per run, and per node a "Node" event
    # "<node>_kernel_time" with its operator type; both with start "ts" and "dur" in microseconds.
    runs = sorted((e for e in events if e.get("cat") == "Session" and e.get("name") == "model_run"),
                  key=lambda e: e["ts"])
    if len(runs) != 1 + repeats:
        raise RuntimeError(f"{path}: onnxruntime's profile holds {len(runs)} model runs, {1 + repeats} expected")
    per_run: list[collections.Counter[str]] = []
    for run in runs[1:]:
        micros: collections.Counter[str] = collections.Counter()
        for e in events:
            if (e.get("cat") == "Node" and e["name"].endswith("_kernel_time")
                    and run["ts"] <= e["ts"] <= run["ts"] + run["dur"]):
                micros[e["args"]["op_name"]] += e["dur"]
        per_run.append(micros)
    medians = {op: statistics.median(m[op] for m in per_run) for op in set().union(*per_run)}
    total = sum(medians.values())
    ranked = sorted(medians.items(), key=lambda item: -item[1])[:top]
    return [(op, us / 1e6 / len(x), us / total) for op, us in ranked]


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--presets", nargs="+", default=["tiny", "vits16"], choices=sorted(PRESETS))
    parser.add_argument("--backends", nargs="+", default=list(BACKENDS), choices=BACKENDS,
                        help="cells to time (torch fp32 is always timed: the others are compared with it)")
    parser.add_argument("--batch", type=int, default=1)
    parser.add_argument("--repeats", type=int, default=5, help="timed runs per cell (median reported)")
    parser.add_argument("--warmup", type=int, default=1, help="untimed runs per cell")
    parser.add_argument("--profile", action="store_true",
                        help="print each onnxruntime cell's kernel seconds per operator type")
    parser.add_argument("--smoke-test", action="store_true",
                        help="tiny config at 32 x 32, T = 2, one repeat, with --profile, 256^2 GEMM peaks")
    args = parser.parse_args(argv)
    threads = torch.get_num_threads()
    overrides: dict = {"model.backbone.weights": None}
    if args.smoke_test:
        args.presets, args.repeats, args.warmup, args.profile = ["tiny"], 1, 0, True
        overrides |= {"data.image_size": 32, "data.clip_len": 2}
    print(describe("auto", torch.device("cpu")))
    sizes = {"fp32": 256, "bf16": 256} if args.smoke_test else {"fp32": 2048, "bf16": 1024}
    peaks = {p: gemm_peak(DTYPES[p], n) for p, n in sizes.items()}
    print(f"GEMM peak, this run: fp32 {peaks['fp32']:.3f} TFLOP/s ({sizes['fp32']}^2), bf16 {peaks['bf16']:.3f} "
          f"TFLOP/s ({sizes['bf16']}^2); torch {torch.__version__}, {threads} threads (onnxruntime too); median of "
          f"{args.repeats}, {args.warmup} warm-up, the backends in turns; RANDOM weights")
    header = (f"{'preset':<8}{'S':>5}{'T':>3}  {'backend':<18}{'s/clip':>9}{'TFLOP/s':>9}{'of peak':>9}"
              f"{'vs torch fp32':>15}")
    print(header)
    print("-" * len(header))
    for preset in args.presets:
        cfg = load_config(PRESETS[preset], overrides)
        size, frames = cfg.data.image_size, cfg.data.clip_len
        torch.manual_seed(0)
        clip = torch.rand(args.batch, frames, 3, size, size)
        flops = forward_flops(cfg, clip) / args.batch
        x = clip.numpy()
        with tempfile.TemporaryDirectory() as tmp:
            timed = {name: net for name, net in networks(cfg, Path(tmp), x, threads).items()
                     if name in args.backends or name == "torch fp32"}
            cells = {name: seconds / args.batch for name, seconds in medians_in_turns(
                {name: lambda n=net, x=x: n(x) for name, net in timed.items()}, args.repeats, args.warmup).items()}
            profiles = {name: kernel_seconds(net.path, x, threads, args.repeats) for name, net in timed.items()
                        if isinstance(net, OnnxNetwork)} if args.profile else {}
        for name, seconds in cells.items():
            peak = peaks["bf16" if "bf16" in name else "fp32"]
            tflops = flops / seconds / 1e12
            print(f"{preset:<8}{size:>5}{frames:>3}  {name:<18}{seconds:>9.4f}{tflops:>9.3f}{tflops / peak:>8.1%}"
                  f"{cells['torch fp32'] / seconds:>14.2f}x", flush=True)
        for name, rows in profiles.items():
            print(f"  {preset} {name}, kernel seconds per clip by operator (median of profiled runs): "
                  + ", ".join(f"{op} {sec:.4f} ({share:.0%})" for op, sec, share in rows), flush=True)


if __name__ == "__main__":
    main()
