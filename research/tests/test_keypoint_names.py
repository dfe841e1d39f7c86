"""`research/keypoint_names.py`: the per-keypoint shares on a closed-form case, and the reading of an evaluation
folder's predictions against its dataset's labels, frame by frame. Its `--smoke-test` run is in
`test_smoke.py`."""

import json

import keypoint_names as kn
import numpy as np
import pytest

from talon.data.formats import read_dataset


def test_two_swapped_names_are_found_but_not_named_and_an_offset_one_is_named_but_not_found():
    true = np.array([[[0.0, 0.0], [50.0, 0.0], [0.0, 100.0]]] * 2)  # (F=2, K=3, 2) pixels
    predicted = np.array([[[50.0, 0.0], [0.0, 0.0], [0.0, 103.0]], [[50.0, 0.0], [0.0, 0.0], [0.0, 110.0]]])
    report = kn.name_report(predicted, true, np.array([100.0, 100.0]), ("a", "b", "c"), near=0.05)
    np.testing.assert_allclose(report.median_error, [0.5, 0.5, (0.03 + 0.10) / 2])
    np.testing.assert_allclose(report.near_own, [0.0, 0.0, 0.5])  # c: 3 px of 100 is near, 10 px is not
    np.testing.assert_allclose(report.near_any, [1.0, 1.0, 0.5])
    np.testing.assert_allclose(report.nearest_is_own, [0.0, 0.0, 1.0])


def test_an_evaluation_folder_is_matched_to_its_labels_by_sequence_and_frame(tiny_dataset, tmp_path):
    dataset = read_dataset(tiny_dataset, "spades", "val")
    frames = [(s.id, f) for s in dataset.sequences for f in s.frames][::-1]  # not the dataset's order
    (tmp_path / "summary.json").write_text(json.dumps({"data": str(tiny_dataset), "format": "spades",
                                                       "split": "val"}))
    np.savez(tmp_path / "predictions.npz", sequence=np.array([s for s, _ in frames]),
             frame=np.array([f.index for _, f in frames]), keypoints_px=np.stack([f.keypoints_2d for _, f in frames]))
    report = kn.report_folder(tmp_path)
    assert report.names == dataset.keypoints.names
    np.testing.assert_allclose(report.median_error, 0.0, atol=1e-12)
    assert report.near_own.min() == report.nearest_is_own.min() == 1.0
    np.savez(tmp_path / "predictions.npz", sequence=np.array(["seq_nope"]), frame=np.array([0]),
             keypoints_px=np.zeros((1, len(report.names), 2)))
    with pytest.raises(ValueError, match=r"no labels for predicted frames \[\('seq_nope', 0\)\]"):
        kn.report_folder(tmp_path)
