"""Pose label CSVs shared by the SPARK stream-2 and SPADES layouts (`Tx, Ty, Tz, Qx, Qy, Qz, Qw`, scalar-last)."""

from __future__ import annotations

import csv
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from talon.data.formats.base import DatasetError, checked_quat, parse_floats, parse_visibility

T_COLUMNS = ("Tx", "Ty", "Tz")
Q_COLUMNS = ("Qx", "Qy", "Qz", "Qw")


def read_label_rows(path: Path, required: tuple[str, ...], num_keypoints: int
                    ) -> Iterator[tuple[dict, np.ndarray, np.ndarray, np.ndarray, str]]:
    """Yield `(row, q, t, source_visibility, where)` for each data row of a label CSV."""
    if not path.is_file():
        raise DatasetError(f"{path}: label file not found")
    with path.open(newline="") as fh:
        reader = csv.DictReader(fh)
        header = reader.fieldnames or []
        missing = [c for c in (*required, *T_COLUMNS, *Q_COLUMNS) if c not in header]
        if missing:
            raise DatasetError(f"{path}: missing columns {missing} (header {header})")
        for lineno, row in enumerate(reader, start=2):
            where = f"{path}:{lineno}"
            if None in row or any(row.get(c) is None for c in header):
                raise DatasetError(f"{where}: expected {len(header)} fields, row is truncated or too long")
            t = parse_floats(row, T_COLUMNS, where)
            q = checked_quat(parse_floats(row, Q_COLUMNS, where), where)
            vis = parse_visibility(row.get("visibility"), num_keypoints, where)
            yield row, q, t, vis, where
