"""Readers of published dataset layouts; each returns the same `Dataset` description (see `base`)."""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path

from talon.data.formats import bop, spades, spark
from talon.data.formats.base import CARD, Dataset, DatasetError, Frame, KeypointModel, Sequence

READERS: dict[str, Callable[[Path, str], Dataset]] = {"spark": spark.read, "spades": spades.read, "bop": bop.read}
FORMATS = tuple(READERS)


def read_dataset(root: str | Path, format: str, split: str) -> Dataset:
    """Read split `split` of the dataset at `root` in layout `format` (one of `FORMATS`)."""
    if format not in READERS:
        raise DatasetError(f"format {format!r}: not one of {list(FORMATS)}")
    root = Path(root)
    if not root.is_dir():
        raise DatasetError(f"{root}: dataset folder not found")
    card = root / CARD
    if card.is_file() and json.loads(card.read_text()).get("splits", {}).get(split) == []:
        raise DatasetError(f"{root}: the {split!r} split is empty ({card.name} lists no sequence for it; a "
                           "generated dataset has every split from 3 sequences on)")
    return READERS[format](root, split)


__all__ = ["Dataset", "DatasetError", "FORMATS", "Frame", "KeypointModel", "READERS", "Sequence", "read_dataset"]
