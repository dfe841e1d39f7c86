"""The embedded default dataset: the synthetic generator's output under a work folder, made once and reused."""

from __future__ import annotations

from pathlib import Path

from talon.data.formats.base import CARD
from talon.data.synthetic import SynthConfig, generate

DEMO = {"sequences": 48, "frames": 40, "width": 1280, "height": 720}
SMOKE = {"sequences": 5, "frames": 24, "width": 320, "height": 180}


def ensure_synthetic(workdir: Path, size: dict[str, int], seed: int = 0, fmt: str = "spades") -> Path:
    """The folder of a complete synthetic dataset of this size and seed, generated if absent."""
    root = Path(workdir) / "data" / f"synthetic-{fmt}-seed{seed}-{size['sequences']}x{size['frames']}"
    if (root / CARD).is_file():
        print(f"reusing the synthetic dataset at {root}")
    else:
        print(f"generating the synthetic dataset at {root} (procedural spacecraft, not real imagery)")
        generate(root, SynthConfig(format=fmt, seed=seed, **size))
    return root
