"""Data pipeline figures: shard throughput (frames/s written by `talon shard`, both cores) and clips/s the Ray
Data clip stream delivers to one consumer with nothing else running. Training-side figures (clips/s consumed,
share of step time waiting for data) come from `benchmarks/train_step.py`.

Synthetic data (procedural spacecraft), generated into a temporary folder unless `--data` is given."""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

from talon.cluster.session import connect
from talon.data.clips import Augment, clip_dataset, epochs_of, train_clips
from talon.data.formats import read_dataset
from talon.data.shards import ShardSpec, write_shards
from talon.data.synthetic import SynthConfig, generate


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--data", help="a SPADES-layout dataset (default: generate one)")
    parser.add_argument("--sequences", type=int, default=4)
    parser.add_argument("--frames", type=int, default=100)
    parser.add_argument("--size", type=int, default=512, help="shard crop size S")
    parser.add_argument("--clip-len", type=int, default=8)
    parser.add_argument("--batch", type=int, default=4)
    parser.add_argument("--actors", type=int, nargs="+", default=[1], help="loader actor counts to measure "
                        "(`train.loader_actors`)")
    parser.add_argument("--smoke-test", action="store_true", help="tiny sizes, seconds")
    args = parser.parse_args()
    if args.smoke_test:
        args.sequences, args.frames, args.size, args.clip_len = 3, 12, 64, 4
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(args.data) if args.data else generate(
            Path(tmp) / "data", SynthConfig(format="spades", sequences=args.sequences, frames=args.frames,
                                            width=320 if args.smoke_test else 1280,
                                            height=180 if args.smoke_test else 720), progress=False)
        ds = read_dataset(root, "spades", "train")
        start = time.perf_counter()
        write_shards(ds, Path(tmp) / "shards", ShardSpec(size=args.size))
        shard_s = time.perf_counter() - start
        print(f"shard: {ds.num_frames} frames -> {args.size}x{args.size} crops in {shard_s:.1f} s = "
              f"{ds.num_frames / shard_s:.1f} frames/s")
        connect()
        clips = epochs_of({e: train_clips(Path(tmp) / "shards", args.clip_len, (4, 8, 12, 16), 0, e)
                           for e in range(3)})
        for actors in args.actors:
            stream = clip_dataset(Path(tmp) / "shards", clips, augment=Augment(), concurrency=actors)
            batches = stream.iter_batches(batch_size=args.batch, batch_format="numpy", prefetch_batches=2)
            start = time.perf_counter()
            first = None
            n = 0
            for batch in batches:
                n += len(batch["clip_id"])
                first = first or time.perf_counter() - start
            total = time.perf_counter() - start
            steady = (n - args.batch) / max(total - first, 1e-9)
            print(f"stream, {actors} loader actor(s): {n} clips of T={args.clip_len} at {args.size}x{args.size} "
                  f"(augmented) in {total:.1f} s = {n / total:.1f} clips/s overall, {steady:.1f} clips/s = "
                  f"{steady * args.clip_len:.0f} frames/s after the first batch ({first:.1f} s start-up)")


if __name__ == "__main__":
    main()
