"""SPADES: per-sequence `<root>/<split>/<sequence>/labels.csv` (`filename, Tx..Tz, Qx..Qw`) beside
`<root>/<split>/<sequence>/images/`, `<root>/camera.json` (`Nu, Nv, cameraMatrix, distCoeffs`),
`<root>/keypoints.json`."""

from __future__ import annotations

from pathlib import Path

from talon.data.formats.base import Dataset, DatasetError, KeypointModel, Sequence, make_frame
from talon.data.formats.csv_labels import read_label_rows
from talon.geometry.camera import Camera


def read(root: Path, split: str) -> Dataset:
    root = Path(root)
    camera = Camera.from_json(root / "camera.json")
    keypoints = KeypointModel.from_json(root / "keypoints.json")
    split_dir = root / split
    if not split_dir.is_dir():
        raise DatasetError(f"{split_dir}: split folder not found")
    sequences = []
    for seq_dir in sorted(p for p in split_dir.iterdir() if p.is_dir()):
        rows = read_label_rows(seq_dir / "labels.csv", ("filename",), len(keypoints.names))
        frames = tuple(make_frame(seq_dir / "images" / row["filename"], i, q, t, camera, keypoints, vis, where)
                       for i, (row, q, t, vis, where) in enumerate(rows))
        if frames:
            sequences.append(Sequence(id=seq_dir.name, camera=camera, frames=frames))
    if not sequences:
        raise DatasetError(f"{split_dir}: no sequence folders with labels.csv")
    return Dataset(root=root, format="spades", split=split, keypoints=keypoints, sequences=tuple(sequences))
