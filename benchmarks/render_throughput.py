"""On-the-fly training data (`data.source: render`) against training: frames rendered per second on one core, at
the preset's crop size, beside the frames per second the preset's training step consumes on the same machine.

    python benchmarks/render_throughput.py                  # tiny_cpu, 1280 x 720 x 8-frame sequences
    python benchmarks/render_throughput.py --repeats 9
    python benchmarks/render_throughput.py data.clip_len=2  # other shapes: config overrides
    python benchmarks/render_throughput.py --smoke-test     # 320 x 180, one repeat, seconds

Render: `talon.data.render_source.RenderLoader` on one batch of the preset's clips (`train.batch_size` clips of
`data.clip_len` frames, strides from `data.train_strides`), each a new sequence of the generator config the
embedded default is made with (SPADES' 1280 x 720 camera, 8-frame sequences), with the training augmentation
(what the stream hands the loop), and without it. One thread (OpenCV; numpy's work here is single-threaded), so
the figure is per core.
Train: `talon.train.step.optimizer_step` on a random batch of the same shapes, on one thread (a Train worker's
default, `TrainJob.torch_threads`).
The two run in turns (`_timing.medians_in_turns`), so the machine's drift falls on both alike; each figure is
the median over `--repeats`, and the ratio is what the issue's target (at least 4) is about. Each is given in
wall-clock time and in this process's CPU time (what a core delivers when other jobs share the machine).
Figures only.
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import cv2
import numpy as np
import torch
from _timing import medians_in_turns

from talon.config.schema import load_config
from talon.data.clips import Augment, train_clips
from talon.data.formats import read_dataset
from talon.data.render_source import RenderLoader, render_config, render_index, render_sequence_id
from talon.data.shards import ShardSpec, keypoint_model, read_manifest, write_shards
from talon.data.synthetic import SynthConfig, generate
from talon.model.losses import token_weight
from talon.model.precision import describe, resolve_precision
from talon.model.talon import build_model
from talon.train.driver import TrainJob
from talon.train.optim import build_optimizer
from talon.train.step import optimizer_step

CPU = torch.device("cpu")


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--config", default="tiny_cpu")
    parser.add_argument("--repeats", type=int, default=7, help="timed rounds (median reported)")
    parser.add_argument("--warmup", type=int, default=1)
    parser.add_argument("--width", type=int, default=1280)
    parser.add_argument("--height", type=int, default=720)
    parser.add_argument("--frames", type=int, default=8, help="frames per generated sequence")
    parser.add_argument("--smoke-test", action="store_true", help="320 x 180, one repeat, no warm-up")
    parser.add_argument("overrides", nargs="*", help="config overrides (key=value) on the preset")
    args = parser.parse_args(argv)
    if args.smoke_test:
        args.width, args.height, args.repeats, args.warmup = 320, 180, 1, 0
    cv2.setNumThreads(1)
    cfg = load_config(args.config, args.overrides)
    d, t = cfg.data, cfg.train
    torch.set_num_threads(TrainJob.torch_threads)
    frames_per_batch = t.batch_size * d.clip_len

    with tempfile.TemporaryDirectory() as tmp:
        data = generate(Path(tmp) / "data", SynthConfig(sequences=3, frames=args.frames, width=args.width,
                                                        height=args.height), workers=1, progress=False)
        shards = Path(tmp) / "shards"
        write_shards(read_dataset(data, "spades", "train"), shards,
                     ShardSpec(size=d.image_size, crop=d.crop, margin=d.crop_margin), workers=1)
        synth = render_config(shards, t.seed)
        augmented = RenderLoader(str(shards), synth, Augment(d.jitter_scale, d.jitter_shift, d.rotate_deg), t.seed)
        plain = RenderLoader(str(shards), synth)
        refs = train_clips(shards, d.clip_len, d.train_strides, t.seed, 0)
        ref = refs[0]
        calls = iter(range(1 << 30))

        def batch_of(loader: RenderLoader) -> Callable[[], object]:
            """One batch of clips through `loader`, each a sequence never rendered before in this run."""
            def load() -> object:
                ids = [next(calls) for _ in range(t.batch_size)]
                return loader({"clip_id": np.array(ids), "epoch": np.zeros(len(ids), int),
                               "file": np.array([render_sequence_id(render_index(0, i)) for i in ids]),
                               "frames": np.array([ref["frames"]] * len(ids)),
                               "counted": np.ones((len(ids), d.clip_len), bool)})
            return load

        precision = resolve_precision(cfg.optim.precision, CPU)
        k = len(keypoint_model(read_manifest(shards)).names)
        model = build_model(cfg.model, k, seed=t.seed).train()
        optimizer = build_optimizer(model, cfg.optim)
        rng = np.random.default_rng(0)
        batch = {"image": rng.integers(0, 256, (t.batch_size, d.clip_len, d.image_size, d.image_size, 3), np.uint8),
                 "keypoints": rng.uniform(-0.8, 0.8, (t.batch_size, d.clip_len, k, 2)).astype(np.float32),
                 "visibility": np.ones((t.batch_size, d.clip_len, k), bool)}
        lam_tok = token_weight(cfg.optim.warmup_epochs, cfg.optim.warmup_epochs, cfg.optim.epochs, cfg.loss.token)

        def train() -> None:
            optimizer_step(model, model, optimizer, batch, cfg, lam_tok, None, precision, CPU)

        cpu: dict[str, list[float]] = {}

        def on_cpu(name: str, fn: Callable[[], object]) -> Callable[[], None]:
            """`fn`, also recording the CPU seconds this process spends in each call."""
            def timed() -> None:
                start = time.process_time()
                fn()
                cpu.setdefault(name, []).append(time.process_time() - start)
            return timed

        fns = {"render": batch_of(augmented), "render only": batch_of(plain), "train": train}
        seconds = medians_in_turns({name: on_cpu(name, fn) for name, fn in fns.items()}, args.repeats, args.warmup,
                                   pause=0.0)
        cpu_s = {name: statistics.median(values[args.warmup:]) for name, values in cpu.items()}

    rendered, consumed = frames_per_batch / seconds["render"], frames_per_batch / seconds["train"]
    print(f"{args.config}: S={d.image_size}, T={d.clip_len}, B={t.batch_size}, {k} keypoints; sequences "
          f"{args.width} x {args.height} x {args.frames} frames; {describe(cfg.optim.precision, CPU)}; "
          f"median of {args.repeats} rounds, {args.warmup} warm-up")
    print(f"render (1 thread, augmentation included): {seconds['render'] * 1e3 / frames_per_batch:.1f} ms/frame, "
          f"{rendered:.1f} frames/s per core (without the augmentation: "
          f"{frames_per_batch / seconds['render only']:.1f} frames/s)")
    print(f"train step ({TrainJob.torch_threads} thread(s)): {seconds['train'] * 1e3:.1f} ms/step, "
          f"{consumed:.1f} frames/s")
    print(f"render / train: {rendered / consumed:.2f}x (target: at least 4x)")
    # CPU seconds are what a core gives: on a machine shared with other jobs the wall clock also counts the waits.
    cpu_rendered, cpu_consumed = frames_per_batch / cpu_s["render"], frames_per_batch / cpu_s["train"]
    print(f"per CPU-second (this process's CPU time, median): render {cpu_rendered:.1f} frames, train "
          f"{cpu_consumed:.1f} frames, render / train {cpu_rendered / cpu_consumed:.2f}x")


if __name__ == "__main__":
    main()
