"""The reference training job that several tests train in other ways and compare with `reference_run`."""

from __future__ import annotations

from pathlib import Path

from talon.config.schema import load_config
from talon.train.driver import TrainJob

REFERENCE = ["optim.epochs=2", "optim.warmup_epochs=1", "train.num_workers=2", "optim.lr=1e-3"]


def reference_job(workdir: Path, data: Path, name: str, *overrides: str, **kwargs) -> TrainJob:
    """The CPU preset on `data` for 2 epochs on 2 DDP workers at lr 1e-3, with further config overrides (after
    `REFERENCE`) and `TrainJob` fields."""
    cfg = load_config("tiny_cpu", [*REFERENCE, *overrides])
    return TrainJob(cfg=cfg, workdir=workdir, data=data, format="spades", run_name=name, **kwargs)
