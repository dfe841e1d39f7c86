"""Evaluation throughput in this process: frames per second of `talon evaluate`'s prediction step (image
reading, crops, model, PnP) for each crop mode, and model passes per clip window. A randomly initialised model
(the cost depends on the architecture, not the weights) on generated 1280 x 720 frames. Prints a table."""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import torch

from talon.config.schema import load_config
from talon.data.formats import read_dataset
from talon.data.synthetic import SynthConfig, generate
from talon.evaluate import CROP_MODES
from talon.evaluate.predict import CropSpec, FrameReader, KeypointSource, ModelKeypoints, predict_sequence
from talon.geometry.crop import CropTransform
from talon.inference import ModelOutput, PoseEstimator
from talon.inference.source import random_init_checkpoint

PRESETS = {"tiny": ("tiny_cpu", []), "vits16": ("vits16_paper", ["data.image_size=512", "data.clip_len=8"])}


class Counted:
    """A keypoint source that counts its model passes."""

    def __init__(self, source: KeypointSource) -> None:
        self.source, self.passes = source, 0

    def __call__(self, frames: list[int], crops: list[CropTransform]) -> ModelOutput:
        self.passes += 1
        return self.source(frames, crops)


def run(preset: str, sequences: int, frames: int, size: tuple[int, int], threads: int) -> list[tuple]:
    torch.set_num_threads(threads)
    name, overrides = PRESETS[preset]
    cfg = load_config(name, overrides)
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp) / "data"
        generate(root, SynthConfig(sequences=sequences, frames=frames, width=size[0], height=size[1], seed=5,
                                   split_fractions=(1.0, 0.0, 0.0)), progress=False)
        dataset = read_dataset(root, "spades", "train")
        estimator = PoseEstimator.from_checkpoint(random_init_checkpoint(Path(tmp) / "ck", cfg, dataset.keypoints))
        estimator.warm_up()
        rows = []
        for mode in CROP_MODES:
            passes = windows = 0
            start = time.perf_counter()
            for seq in dataset.sequences:
                source = Counted(ModelKeypoints(estimator, FrameReader(seq)))
                predict_sequence(seq, source, CropSpec.of(cfg.data), cfg.data.clip_len, dataset.keypoints.points,
                                 mode)
                passes += source.passes
                windows += -(-len(seq.frames) // cfg.data.clip_len)
            seconds = time.perf_counter() - start
            rows.append((mode, dataset.num_frames / seconds, passes / windows, seconds))
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--preset", default="tiny", choices=sorted(PRESETS))
    parser.add_argument("--sequences", type=int, default=4)
    parser.add_argument("--frames", type=int, default=48)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--smoke-test", action="store_true", help="2 sequences x 8 frames at 320 x 180")
    args = parser.parse_args()
    if args.smoke_test:
        args.sequences, args.frames, size = 2, 8, (320, 180)
    else:
        size = (1280, 720)
    rows = run(args.preset, args.sequences, args.frames, size, args.threads)
    print(f"preset {args.preset}, {args.sequences} x {args.frames} frames at {size[0]}x{size[1]}, "
          f"{args.threads} threads, random weights")
    print(f"{'crop':10s} {'frames/s':>9s} {'passes/window':>14s} {'seconds':>8s}")
    for mode, fps, passes, seconds in rows:
        print(f"{mode:10s} {fps:9.2f} {passes:14.2f} {seconds:8.2f}")


if __name__ == "__main__":
    main()
