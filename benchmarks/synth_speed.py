"""Synthetic generator speed: generate sequences x frames at W x H into a temporary folder and print the
total seconds and frames per second, and the CPU seconds spent (this process and its workers), which stay
meaningful when other jobs share the cores.

    .venv/bin/python benchmarks/synth_speed.py                 # 20 x 100 at 1280 x 720, 2 workers
    .venv/bin/python benchmarks/synth_speed.py --smoke-test    # 2 x 3 at 320 x 180, seconds
"""

from __future__ import annotations

import argparse
import resource
import tempfile
import time
from pathlib import Path

from talon.data.synthetic import SynthConfig, generate_dataset


def _cpu_seconds() -> float:
    """User + system CPU time of this process and its finished children (the pool's workers)."""
    own, kids = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + kids.ru_utime + kids.ru_stime


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--sequences", type=int, default=20)
    parser.add_argument("--frames", type=int, default=100)
    parser.add_argument("--width", type=int, default=1280)
    parser.add_argument("--height", type=int, default=720)
    parser.add_argument("--format", default="spades", choices=("spark", "spades", "bop"))
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--smoke-test", action="store_true", help="a tiny run (2 x 3 at 320 x 180) in seconds")
    args = parser.parse_args(argv)
    if args.smoke_test:
        args.sequences, args.frames, args.width, args.height = 2, 3, 320, 180
    cfg = SynthConfig(format=args.format, sequences=args.sequences, frames=args.frames, width=args.width,
                      height=args.height, seed=args.seed)
    with tempfile.TemporaryDirectory(prefix="synth_speed_") as tmp:
        cpu0 = _cpu_seconds()
        start = time.perf_counter()
        out = generate_dataset(Path(tmp) / "data", cfg, workers=args.workers, progress=not args.smoke_test)
        seconds = time.perf_counter() - start
        cpu = _cpu_seconds() - cpu0
        size_mb = sum(p.stat().st_size for p in out.rglob("*") if p.is_file()) / 1e6
    frames = cfg.sequences * cfg.frames
    result = {"sequences": cfg.sequences, "frames": frames, "size": f"{cfg.width}x{cfg.height}",
              "workers": args.workers, "seconds": round(seconds, 2), "frames_per_s": round(frames / seconds, 1),
              "cpu_seconds": round(cpu, 1), "megabytes": round(size_mb, 1)}
    print(f"synth: {cfg.sequences} x {cfg.frames} frames at {cfg.width}x{cfg.height}, {args.workers} workers: "
          f"{seconds:.1f} s total, {frames / seconds:.1f} frames/s, {cpu:.1f} CPU s "
          f"({1000 * cpu / frames:.0f} ms/frame), {size_mb:.0f} MB")
    return result


if __name__ == "__main__":
    main()
