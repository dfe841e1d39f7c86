"""SPARK stream-2: `<root>/<split>/<split>.csv` (`sequence, filename, Tx..Tz, Qx..Qw`), images at
`<root>/<split>/images/<sequence>/<filename>`, `<root>/camera.json`, `<root>/keypoints.json`.
Without a `sequence` column, the image's parent folder (found under `images/`) names the sequence."""

from __future__ import annotations

from pathlib import Path

from talon.data.formats.base import Dataset, DatasetError, Frame, KeypointModel, Sequence, make_frame
from talon.data.formats.csv_labels import read_label_rows
from talon.geometry.camera import Camera


def _locate(images: Path, filename: str, where: str) -> tuple[str, Path]:
    matches = sorted(images.glob(f"*/{filename}"))
    if not matches:
        raise DatasetError(f"{where}: image {filename!r} not found under {images}/<sequence>/")
    if len(matches) > 1:
        raise DatasetError(f"{where}: image {filename!r} is in several sequences ({[m.parent.name for m in matches]}); "
                           f"add a `sequence` column")
    return matches[0].parent.name, matches[0]


def read(root: Path, split: str) -> Dataset:
    root = Path(root)
    camera = Camera.from_json(root / "camera.json")
    keypoints = KeypointModel.from_json(root / "keypoints.json")
    images = root / split / "images"
    frames: dict[str, list[Frame]] = {}
    for row, q, t, vis, where in read_label_rows(root / split / f"{split}.csv", ("filename",), len(keypoints.names)):
        if row.get("sequence"):
            seq, image = row["sequence"], images / row["sequence"] / row["filename"]
        else:
            seq, image = _locate(images, row["filename"], where)
        bucket = frames.setdefault(seq, [])
        bucket.append(make_frame(image, len(bucket), q, t, camera, keypoints, vis, where))
    if not frames:
        raise DatasetError(f"{root / split / f'{split}.csv'}: no rows")
    sequences = tuple(Sequence(id=s, camera=camera, frames=tuple(f)) for s, f in frames.items())
    return Dataset(root=root, format="spark", split=split, keypoints=keypoints, sequences=sequences)
