"""The main job on the embedded default: generate the synthetic dataset (reused when complete), print each
split's summary with a labelled contact sheet, then train the tiny CPU preset with 2 DDP workers on a local Ray,
logging to the SQLite MLflow store in the work folder, and print the per-epoch summary."""

from __future__ import annotations

import argparse
from pathlib import Path

from talon.data.embedded import DEMO, SMOKE, ensure_synthetic
from talon.data.formats import read_dataset
from talon.data.preview import contact_sheet
from talon.data.summary import format_summary, summarize_dataset
from talon.train import entry

SPLITS = ("train", "val", "test")


def run_demo(workdir: Path, smoke_test: bool = False, fmt: str = "spades") -> int:
    root = ensure_synthetic(workdir, SMOKE if smoke_test else DEMO, fmt=fmt)
    for split in SPLITS:
        ds = read_dataset(root, fmt, split)
        print(format_summary(summarize_dataset(ds)))
        print(f"  preview: {contact_sheet(ds, Path(workdir) / 'previews' / f'{split}.png')}")
    parser = argparse.ArgumentParser()
    entry.add_arguments(parser)
    args = parser.parse_args([
        "--config", "tiny_cpu", "--data", str(root), "--format", fmt, "--workdir", str(workdir),
        "--run-name", "demo-smoke" if smoke_test else "demo", "--register", "champion",
        "train.num_workers=2", *(["optim.epochs=2"] if smoke_test else []),
    ])
    return entry.run(args)
