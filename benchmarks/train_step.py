"""The training figures of a preset, in one run: the in-process optimiser step against the machine's GEMM peak, and
the real training loop (TorchTrainer, Ray Data, MLflow reporting, checkpoints) on the same shapes against that
step, for each worker layout asked for.

    python benchmarks/train_step.py                                  # tiny_cpu, its batch, layouts 1x2 and 2x1
    python benchmarks/train_step.py --config tiny_cpu --batch 2 --layouts 1x2 --epochs 4
    python benchmarks/train_step.py --smoke-test                     # tiny data, 1 layout, 2 epochs
    python benchmarks/train_step.py --layouts 2x1 model.backbone.embed_dim=384 model.backbone.num_heads=6 \
        model.backbone.weights=null                                  # other shapes: config overrides
    python benchmarks/train_step.py --step-only model.backbone.embed_dim=384 ...    # the in-process step alone

In-process step (no Ray): `talon.train.step.optimizer_step` on a random batch of the preset's shapes (the token
loss on), FLOPs per step counted by torch's FLOP counter, the median step time over `--repeats`, and the same
run's fp32/bf16 GEMM peak (`_peak.py`) at the same thread count, in the precision `optim.precision` resolves to.

The loop, per layout `WxN` (W DDP workers x N intra-op threads), one fit each, all on one Ray session:
- steady frames/s: the mean of `train/clips_per_s` x T over the epochs after the first (the first holds the
  stream's start-up), and its ratio to the in-process step's frames/s on the same cores (W x the N-thread step);
- epoch overhead: the share of an epoch not in training steps (validation, checkpoint, report), epochs after the
  first;
- data CPU: CPU seconds of the Ray Data loader actors over those of the training workers, whole fit (sampled:
  `ActorCpu`), and the data wait (`train/data_wait_frac`, epochs after the first);
- start-up: from `fit()` to the end of the first training step (shards and the MLflow run made before), and the
  part of it before the worker's function began (Ray Train's: its controller, placement group, worker group).
Ray Train's floor: a `TorchTrainer` fit of a function that returns at once, on one 1-CPU worker: its wall time,
when its function began, and the machine's busy CPU seconds over it (every process: /proc/stat).
Synthetic data (procedural spacecraft, `--sequences` x `--frames` at 640 x 360) in a temporary folder. Figures
only: nothing here asserts a time.
"""

from __future__ import annotations

import argparse
import math
import os
import statistics
import tempfile
import threading
import time
from pathlib import Path

import numpy as np
import torch
from _peak import count_flops, gemm_peak
from _timing import median_seconds

from talon.cluster.session import connect
from talon.config.schema import TalonConfig, load_config
from talon.data.shard_splits import shard_splits
from talon.data.shards import keypoint_model, read_manifest
from talon.data.synthetic import SynthConfig, generate
from talon.model.losses import token_weight
from talon.model.precision import describe, resolve_precision
from talon.model.talon import build_model
from talon.train.driver import TrainJob, fit, start_tracking
from talon.train.optim import build_optimizer
from talon.train.step import optimizer_step

CPU = torch.device("cpu")
DATA_ACTORS = ("MapWorker",)  # Ray Data's loader actors (`ClipLoader`), by class name
TRAIN_ACTORS = ("RayTrainWorker",)


def random_batch(cfg: TalonConfig, num_keypoints: int, batch: int, seed: int = 0) -> dict[str, np.ndarray]:
    """A clip batch as the Ray Data stream hands it out: image `(B, T, S, S, 3)` uint8, keypoints `(B, T, K, 2)`
    normalised, visibility `(B, T, K)`."""
    rng = np.random.default_rng(seed)
    b, t, s, k = batch, cfg.data.clip_len, cfg.data.image_size, num_keypoints
    return {"image": rng.integers(0, 256, (b, t, s, s, 3), dtype=np.uint8),
            "keypoints": rng.uniform(-0.8, 0.8, (b, t, k, 2)).astype(np.float32),
            "visibility": np.ones((b, t, k), bool)}


def in_process_step(cfg: TalonConfig, num_keypoints: int, batch: int, threads: int, repeats: int,
                    peak_max_n: int = 4096) -> dict[str, float]:
    """The optimiser step without Ray at `threads` intra-op threads: FLOPs, median seconds, GEMM peak (square
    products up to `peak_max_n`)."""
    torch.set_num_threads(threads)
    precision = resolve_precision(cfg.optim.precision, CPU)
    torch.manual_seed(cfg.train.seed)
    model = build_model(cfg.model, num_keypoints, seed=cfg.train.seed).train()
    optimizer = build_optimizer(model, cfg.optim)
    data = random_batch(cfg, num_keypoints, batch)
    lam_tok = token_weight(cfg.optim.warmup_epochs, cfg.optim.warmup_epochs, cfg.optim.epochs, cfg.loss.token)

    def step() -> None:
        optimizer_step(model, model, optimizer, data, cfg, lam_tok, None, precision, CPU)

    flops = count_flops(step)
    seconds = median_seconds(step, repeats, warmup=3)
    peak, n = gemm_peak(precision, repeats=5, max_n=peak_max_n)
    return {"flops": flops, "seconds": seconds, "peak": peak, "peak_n": n,
            "frames_per_s": batch * cfg.data.clip_len / seconds}


class ActorCpu:
    """CPU seconds (user + system) of this Ray cluster's live actors, by class name, sampled every `every` seconds
    in a thread (the state API for the actors, /proc for their CPU: actors on this machine). Each actor's last
    reading counts, so one that exits between samples loses at most its last interval."""

    def __init__(self, every: float = 1.0) -> None:
        self.every, self.seen, self.missed = every, {}, 0  # seen: pid -> (class name, cpu seconds)
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.tick = os.sysconf("SC_CLK_TCK")

    def __enter__(self) -> ActorCpu:
        self.thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop.set()
        self.thread.join()

    def _run(self) -> None:
        from ray.util.state import list_actors

        while not self.stop.wait(self.every):
            try:
                actors = list_actors(filters=[("state", "=", "ALIVE")], limit=1000, timeout=30,
                                     raise_on_missing_output=False)
            except Exception as err:  # the state API busy on a loaded machine: this sample is skipped, said once
                self.missed += 1
                if self.missed == 1:
                    print(f"actor CPU sampling: a sample failed ({type(err).__name__}); later ones go on", flush=True)
                continue
            for actor in actors:
                try:
                    stat = Path(f"/proc/{actor.pid}/stat").read_text()
                except (OSError, TypeError):  # gone, or on another node
                    continue
                fields = stat[stat.rindex(")") + 2:].split()  # after `pid (comm)`: state ppid ... utime stime
                self.seen[actor.pid] = (actor.class_name, (int(fields[11]) + int(fields[12])) / self.tick)

    def seconds(self, names: tuple[str, ...]) -> float:
        return sum(cpu for name, cpu in self.seen.values() if any(n in name for n in names))


def busy_cpu_s() -> float:
    """CPU seconds this machine has spent busy (every process, not idle or waiting on I/O) since boot."""
    # The first line: cpu user nice system idle iowait irq softirq steal guest guest_nice. Guest time is within
    # user; steal is time the hypervisor gave other machines, not this one's work.
    user, nice, system, _idle, _iowait, irq, softirq = (
        int(v) for v in Path("/proc/stat").read_text().splitlines()[0].split()[1:8])
    return (user + nice + system + irq + softirq) / os.sysconf("SC_CLK_TCK")


def return_at_once(config: dict) -> None:
    """Ray Train's floor: a training function that writes when it began (to a file: the local machine) and returns."""
    Path(config["began"]).write_text(repr(time.time()))


def ray_train_floor(workdir: Path) -> dict[str, float]:
    """One fit of `return_at_once` on one 1-CPU worker: seconds to its function, in all, and busy CPU seconds."""
    from ray.train import RunConfig, ScalingConfig
    from ray.train.torch import TorchTrainer

    began = workdir / "floor-began"
    trainer = TorchTrainer(return_at_once, train_loop_config={"began": str(began)},
                           scaling_config=ScalingConfig(num_workers=1, resources_per_worker={"CPU": 1}),
                           run_config=RunConfig(name="ray-train-floor", storage_path=str(workdir / "floor")))
    cpu, started = busy_cpu_s(), time.time()
    trainer.fit()
    return {"to_function_s": float(began.read_text()) - started, "wall_s": time.time() - started,
            "cpu_s": busy_cpu_s() - cpu}


def loop_figures(cfg: TalonConfig, workdir: Path, data: Path, layout: str) -> dict[str, float]:
    """One fit of `cfg` at `layout` (`WxN`); the loop's figures over the epochs after the first."""
    workers, threads = (int(v) for v in layout.split("x"))
    cfg = cfg.model_copy(update={"train": cfg.train.model_copy(update={"num_workers": workers})})
    job = TrainJob(cfg=cfg, workdir=workdir, data=data, format="spades", run_name=f"train-step-{layout}",
                   cpus_per_worker=float(threads), torch_threads=threads)
    tracking = start_tracking(job)
    with ActorCpu() as cpu:
        started = time.time()
        history = fit(job, *tracking).history
    steady = history[1:] or history
    frames = [row["train/clips_per_s"] * cfg.data.clip_len for row in steady]
    # An epoch's report ends after its own row is written: it is the next row's `time/report_s`.
    spans = [(row["time/train_s"], row["time/val_s"] + after["time/report_s"])
             for row, after in zip(history[1:-1] or history[:-1], history[2:] or history[1:], strict=True)]
    return {"frames_per_s": statistics.mean(frames),
            "overhead": statistics.mean(other / (train + other) for train, other in spans) if spans else math.nan,
            "data_cpu": cpu.seconds(DATA_ACTORS) / train_cpu if (train_cpu := cpu.seconds(TRAIN_ACTORS)) else math.nan,
            "data_wait": statistics.mean(row["train/data_wait_frac"] for row in steady),
            "startup_s": history[0]["time/first_step_at"] - started,
            "ray_train_s": history[0]["time/worker_start_at"] - started, "epochs": len(history)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--config", default="tiny_cpu")
    parser.add_argument("--batch", type=int, help="clips per worker step (default: the preset's)")
    parser.add_argument("--layouts", nargs="+", default=["1x2", "2x1"], help="WxN: W workers x N threads each")
    parser.add_argument("--epochs", type=int, default=4, help="epochs per fit (the first is not steady state)")
    parser.add_argument("--repeats", type=int, default=20, help="timed in-process steps (median reported)")
    parser.add_argument("--sequences", type=int, default=24)
    parser.add_argument("--frames", type=int, default=40)
    parser.add_argument("--smoke-test", action="store_true", help="small data, one 1x1 layout, 2 epochs")
    parser.add_argument("--step-only", action="store_true", help="the in-process step at the layouts' thread counts "
                        "alone, no fits")
    parser.add_argument("overrides", nargs="*", help="config overrides (key=value) on the preset")
    args = parser.parse_args()
    if args.smoke_test:
        args.layouts, args.epochs, args.repeats, args.sequences, args.frames = ["1x1"], 2, 2, 5, 12
    overrides = [f"optim.epochs={args.epochs}", "optim.warmup_epochs=1", "train.use_gpu=false"]
    batch = [f"train.batch_size={args.batch}"] * bool(args.batch)
    cfg = load_config(args.config, [*overrides, *batch, *args.overrides])
    d, b = cfg.data, cfg.train.batch_size
    print(f"{' '.join([args.config, *args.overrides])}: S={d.image_size}, T={d.clip_len}, batch {b} clips/worker step, "
          f"{describe(cfg.optim.precision, CPU)}, torch {torch.__version__}, {os.cpu_count()} CPUs, "
          f"load average {' '.join(f'{v:.2f}' for v in os.getloadavg())}")
    with tempfile.TemporaryDirectory() as tmp:
        data = generate(Path(tmp) / "data", SynthConfig(format="spades", sequences=args.sequences, frames=args.frames,
                                                        width=640, height=360), progress=False)
        shards = shard_splits(cfg, Path(tmp), data, "spades")  # made here, so fit's start-up is Ray's alone
        k = len(keypoint_model(read_manifest(shards["train"])).names)
        steps = {n: in_process_step(cfg, k, b, n, args.repeats, 512 if args.smoke_test else 4096)
                 for n in sorted({int(layout.split("x")[1]) for layout in args.layouts})}
        print(f"\nin-process optimiser step ({k} keypoints, token loss on; median of {args.repeats}):")
        print(f"{'threads':>7} {'GFLOP':>7} {'ms/step':>8} {'frames/s':>9} {'GEMM peak GFLOP/s':>18} {'% peak':>7}")
        for n, s in steps.items():
            print(f"{n:>7} {s['flops'] / 1e9:>7.2f} {1e3 * s['seconds']:>8.1f} {s['frames_per_s']:>9.1f} "
                  f"{s['peak'] / 1e9:>11.1f} (n={s['peak_n']}) {100 * s['flops'] / s['seconds'] / s['peak']:>6.1f}",
                  flush=True)
        if args.step_only:
            return
        torch.set_num_threads(1)  # the fits' workers own the cores now
        connect()
        floor = ray_train_floor(Path(tmp))
        rows = {layout: loop_figures(cfg, Path(tmp), data, layout) for layout in args.layouts}
    print(f"\ntraining loop (TorchTrainer, Ray Data, MLflow, checkpoints; {args.epochs} epochs per fit, one Ray "
          f"session; load average now {' '.join(f'{v:.2f}' for v in os.getloadavg())}):")
    print(f"{'layout':>6} {'frames/s':>9} {'/ step':>7} {'overhead':>9} {'data CPU':>9} {'data wait':>10} "
          f"{'start-up s':>11} {'of it Ray Train':>16}")
    for layout, r in rows.items():
        workers, threads = (int(v) for v in layout.split("x"))
        ratio = r["frames_per_s"] / (workers * steps[threads]["frames_per_s"])
        print(f"{layout:>6} {r['frames_per_s']:>9.1f} {100 * ratio:>6.1f}% {100 * r['overhead']:>8.1f}% "
              f"{100 * r['data_cpu']:>8.1f}% {100 * r['data_wait']:>9.1f}% {r['startup_s']:>11.1f} "
              f"{r['ray_train_s']:>16.1f}")
    print(f"\nRay Train's floor (a fit of a function that returns at once, 1 worker x 1 CPU, before the fits above): "
          f"its function began after {floor['to_function_s']:.1f} s; the fit took {floor['wall_s']:.1f} s and "
          f"{floor['cpu_s']:.1f} busy CPU seconds of the machine's {os.cpu_count()} cores")


if __name__ == "__main__":
    main()
