"""The embedded default dataset: the synthetic generator's output under a work folder, made once and reused."""

from __future__ import annotations

from pathlib import Path

from talon.data.formats.base import CARD
from talon.data.synthetic import DEFAULT_TARGET, SynthConfig, generate

# Many short sequences rather than a few long ones: each sequence holds one slowly tumbling attitude, so 240
# sequences spread the training split over 168 attitudes of SO(3) (48 x 40 gave 34, which a ViT memorises:
# validation error stayed at the crop-centre predictor's), in about as many frames (1,920). 8 frames still give
# T = 4 clips at strides 1 and 2.
DEMO = {"sequences": 240, "frames": 8, "width": 1280, "height": 720}
SMOKE = {"sequences": 5, "frames": 24, "width": 320, "height": 180}


def ensure_synthetic(workdir: Path, size: dict[str, int], seed: int = 0, fmt: str = "spades") -> Path:
    """The folder of a complete synthetic dataset of this size and seed, generated if absent. Its name holds the
    default target's, so that a folder of another target (the legacy one's `synthetic-spades-seed0-240x8`, named
    before targets had names) is never reused for it."""
    name = f"synthetic-{fmt}-{DEFAULT_TARGET}-seed{seed}-{size['sequences']}x{size['frames']}"
    root = Path(workdir) / "data" / name
    if (root / CARD).is_file():
        print(f"reusing the synthetic dataset at {root}")
    else:
        print(f"generating the synthetic dataset at {root} (procedural spacecraft, not real imagery)")
        generate(root, SynthConfig(format=fmt, seed=seed, **size))
    return root
