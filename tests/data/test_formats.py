"""Every reader reads every generated layout, and they agree; malformed inputs fail naming file and row."""

import csv
import shutil
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from talon.data.formats import FORMATS, DatasetError, read_dataset
from talon.data.synthetic import SynthConfig, generate

SPLITS = ("train", "val", "test")


@pytest.fixture(scope="module")
def layouts(tmp_path_factory) -> dict[str, Path]:
    base = tmp_path_factory.mktemp("layouts")
    roots = {}
    for fmt in FORMATS:
        roots[fmt] = base / fmt
        generate(roots[fmt], SynthConfig(format=fmt, sequences=3, frames=4, width=320, height=180, seed=11))
    return roots


def _labels(root: Path, fmt: str) -> dict[tuple[str, int], tuple[np.ndarray, np.ndarray]]:
    out = {}
    for split in SPLITS:
        for seq in read_dataset(root, fmt, split).sequences:
            for f in seq.frames:
                out[(seq.id, f.index)] = (f.q, f.t)
    return out


@pytest.mark.parametrize("fmt", FORMATS)
def test_each_reader_reads_its_generated_layout(layouts, fmt):
    total = 0
    for split in SPLITS:
        ds = read_dataset(layouts[fmt], fmt, split)
        assert ds.split == split and ds.format == fmt
        K = len(ds.keypoints.names)
        assert K >= 8 and ds.keypoints.diameter > 0
        for seq in ds.sequences:
            assert [f.index for f in seq.frames] == list(range(4))
            for f in seq.frames:
                assert f.image.is_file()
                assert np.linalg.norm(f.q) == pytest.approx(1.0) and f.q[3] >= 0 and f.t[2] > 0
                # expected by hand: scipy's rotation and the pinhole model (generated cameras have no distortion)
                in_cam = Rotation.from_quat(f.q).apply(ds.keypoints.points) + f.t
                K_ = seq.camera.K
                uv = in_cam[:, :2] / in_cam[:, 2:] * [K_[0, 0], K_[1, 1]] + [K_[0, 2], K_[1, 2]]
                assert not np.any(seq.camera.dist)
                np.testing.assert_allclose(f.keypoints_2d, uv, rtol=1e-9, atol=1e-6)
                assert f.visibility.shape == (K,) and f.visibility.any()
                x0, y0, x1, y1 = f.bbox
                assert 0 <= x0 < x1 <= seq.camera.width - 1 and 0 <= y0 < y1 <= seq.camera.height - 1
        total += len(ds.sequences)
    assert total == 3


def test_labels_agree_across_the_three_layouts(layouts):
    ref = _labels(layouts["spades"], "spades")
    assert len(ref) == 12
    for fmt, atol in (("spark", 1e-9), ("bop", 1e-6)):
        other = _labels(layouts[fmt], fmt)
        assert other.keys() == ref.keys()
        for key, (q, t) in ref.items():
            np.testing.assert_allclose(other[key][0], q, atol=atol)
            np.testing.assert_allclose(other[key][1], t, atol=atol)


def test_bop_keypoints_are_the_corners_of_the_model_box(layouts):
    kp = read_dataset(layouts["bop"], "bop", "train").keypoints
    assert kp.points.shape == (8, 3)
    lo, hi = kp.points.min(axis=0), kp.points.max(axis=0)
    assert np.all(hi > lo)
    assert np.all(np.isclose(kp.points, lo) | np.isclose(kp.points, hi))
    assert len(np.unique(kp.points.round(9), axis=0)) == 8


def _copy(layouts, fmt, tmp_path) -> Path:
    dst = tmp_path / fmt
    shutil.copytree(layouts[fmt], dst)
    return dst


def _spades_labels(root: Path) -> Path:
    return next((root / "train").glob("*/labels.csv"))


def test_truncated_csv_names_file_and_row(layouts, tmp_path):
    root = _copy(layouts, "spades", tmp_path)
    labels = _spades_labels(root)
    lines = labels.read_text().splitlines()
    lines[2] = ",".join(lines[2].split(",")[:5])
    labels.write_text("\n".join(lines) + "\n")
    with pytest.raises(DatasetError, match=rf"{labels}:3: .*truncated"):
        read_dataset(root, "spades", "train")


def test_missing_image_names_the_image(layouts, tmp_path):
    root = _copy(layouts, "spark", tmp_path)
    victim = sorted((root / "train" / "images").rglob("*.jpg"))[1]
    victim.unlink()
    with pytest.raises(DatasetError, match=rf"train\.csv:\d+: image {victim} not found"):
        read_dataset(root, "spark", "train")


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        (lambda row: {**row, "Tz": "far"}, r":2: column 'Tz': cannot parse 'far'"),
        (lambda row: {**row, "Qw": "3.0"}, r":2: quaternion .* is not unit"),
        (lambda row: {k: v for k, v in row.items() if k != "Qx"}, r"missing columns \['Qx'\]"),
    ],
)
def test_malformed_rows_are_named(layouts, tmp_path, edit, message):
    root = _copy(layouts, "spades", tmp_path)
    labels = _spades_labels(root)
    with labels.open(newline="") as fh:
        rows = list(csv.DictReader(fh))
    rows = [edit(r) for r in rows]
    with labels.open("w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    with pytest.raises(DatasetError, match=message):
        read_dataset(root, "spades", "train")


def test_spark_without_sequence_column_uses_the_image_folder(layouts, tmp_path):
    root = _copy(layouts, "spark", tmp_path)
    labels = root / "train" / "train.csv"
    with labels.open(newline="") as fh:
        rows = list(csv.DictReader(fh))
    with labels.open("w", newline="") as fh:
        fields = [k for k in rows[0] if k != "sequence"]
        writer = csv.DictWriter(fh, fieldnames=fields, extrasaction="ignore")
        writer.writeheader()
        writer.writerows(rows)
    with_col = read_dataset(layouts["spark"], "spark", "train")
    without = read_dataset(root, "spark", "train")
    assert [s.id for s in without.sequences] == [s.id for s in with_col.sequences]
    assert [len(s.frames) for s in without.sequences] == [len(s.frames) for s in with_col.sequences]


def test_missing_camera_and_unknown_format(layouts, tmp_path):
    root = _copy(layouts, "spades", tmp_path)
    (root / "camera.json").unlink()
    with pytest.raises(Exception, match=r"camera\.json: camera file not found"):
        read_dataset(root, "spades", "train")
    with pytest.raises(DatasetError, match="format 'coco': not one of"):
        read_dataset(root, "coco", "train")
