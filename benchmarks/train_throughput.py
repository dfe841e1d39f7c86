"""Training throughput through the real driver (Ray Train, Ray Data stream, MLflow in a temp folder): clips/s
consumed by training and the share of epoch time spent waiting for data, per epoch, for a preset.

    python benchmarks/train_throughput.py --config tiny_cpu
    python benchmarks/train_throughput.py --config vits16_paper --size 512 --workers 1 --threads 2

The preset's backbone (tiny_cpu: the shipped stand-in) on synthetic data (procedural spacecraft, 24 sequences
x 40 frames at 640 x 360 by default, so validation has unseen sequences to fall on); the first epoch includes
the stream's start-up, so read the later epochs for steady state. Per epoch it prints the throughput and the
train and validation heatmap losses."""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

import torch

from talon.config import load_config
from talon.data.synthetic import SynthConfig, generate
from talon.precision import describe
from talon.train.driver import TrainJob, fit, start_tracking
from talon.train.session import connect


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--config", default="tiny_cpu")
    parser.add_argument("--size", type=int, help="crop size S (default: the preset's)")
    parser.add_argument("--clip-len", type=int, help="frames per clip T (default: the preset's)")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--threads", type=int, default=1, help="torch threads per worker")
    parser.add_argument("--epochs", type=int, default=3)
    parser.add_argument("--sequences", type=int, default=24)
    parser.add_argument("--frames", type=int, default=40)
    parser.add_argument("--batch", type=int, help="clips per worker step (default: the preset's)")
    parser.add_argument("--smoke-test", action="store_true", help="tiny preset, 2 epochs, small data")
    args = parser.parse_args()
    if args.smoke_test:
        args.config, args.epochs, args.sequences, args.frames = "tiny_cpu", 2, 5, 12
    overrides = [f"optim.epochs={args.epochs}", "optim.warmup_epochs=1", f"train.num_workers={args.workers}",
                 "train.use_gpu=false"]
    overrides += [f"data.image_size={args.size}"] * bool(args.size) + [f"data.clip_len={args.clip_len}"] * bool(
        args.clip_len) + [f"train.batch_size={args.batch}"] * bool(args.batch)
    cfg = load_config(args.config, overrides)
    with tempfile.TemporaryDirectory() as tmp:
        data = generate(Path(tmp) / "data", SynthConfig(format="spades", sequences=args.sequences, frames=args.frames,
                                                        width=640, height=360), progress=False)
        job = TrainJob(cfg=cfg, workdir=Path(tmp), data=data, format="spades", run_name="throughput",
                       torch_threads=args.threads, cpus_per_worker=1.0)
        connect()
        outcome = fit(job, *start_tracking(job))
    d = cfg.data
    print(f"{args.config}: S={d.image_size}, T={d.clip_len}, {args.workers} workers x {args.threads} threads, "
          f"batch {cfg.train.batch_size}/worker, {describe(cfg.optim.precision, torch.device('cpu'))}")
    print(f"{'epoch':>5} {'clips/s':>9} {'data wait':>10} {'train/loss':>11} {'val/loss_hm':>12} {'val/E_R_deg':>12}")
    for row in outcome.history:
        print(f"{row['epoch']:5.0f} {row['train/clips_per_s']:9.2f} {100 * row['train/data_wait_frac']:9.1f}% "
              f"{row['train/loss']:11.4f} {row['val/loss_hm']:12.4f} {row['val/E_R_deg']:12.2f}")


if __name__ == "__main__":
    main()
