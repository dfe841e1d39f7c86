"""Per-sequence prediction: crop modes, windows, PnP and the metrics, against ground-truth-derived keypoints."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import cv2
import numpy as np
import pytest
from blobs import CAMERA, KEYPOINTS, POINTS, BlobKeypoints, render
from oracle import Oracle
from scipy.spatial.transform import Rotation

from talon.config.schema import load_config
from talon.data.formats import read_dataset
from talon.data.formats.base import Dataset, DatasetError, Frame, Sequence
from talon.evaluate.predict import CropSpec, FrameReader, ModelKeypoints, predict_sequence
from talon.evaluate.results import frame_table, summary
from talon.geometry.camera import Camera, project
from talon.geometry.crop import CropTransform, bbox_from_points, crop_from_bbox, full_frame_crop
from talon.geometry.rotations import matrix_to_quat, quat_to_matrix
from talon.inference import ModelOutput, PoseEstimator, TorchNetwork

SPEC = CropSpec(size=128, margin=0.15, full_frames=False)
T = 4


@pytest.fixture(scope="module")
def dataset(tiny_dataset) -> Dataset:
    return read_dataset(tiny_dataset, "spades", "train")


def _evaluate(dataset: Dataset, mode: str, **offset) -> dict:
    points = dataset.keypoints.points
    preds = {s.id: predict_sequence(s, Oracle(s, points, **offset), SPEC, T, points, mode) for s in dataset.sequences}
    table = frame_table(dataset, preds)
    return summary(table, dataset.keypoints, {"crop": mode}), table


@pytest.mark.parametrize("mode", ["gt", "full", "tracking"])
def test_keypoints_from_ground_truth_give_zero_errors_and_full_add(dataset, mode):
    result, table = _evaluate(dataset, mode)
    assert result["frames"] == dataset.num_frames and result["failures"] == 0
    assert result["E_R_deg"] < 1e-4 and result["E_t_norm"] < 1e-7 and result["E_P"] < 1e-6
    assert result["E_P_speedplus"] == 0.0
    assert result["ADD_0.1d"] == 1.0
    assert all(result[f"ADD_0.1d_{b}"] == 1.0 for b in ("near", "medium", "far"))
    np.testing.assert_allclose(np.abs(np.sum(table.q * table.q_gt, axis=1)), 1.0, atol=1e-9)


def test_a_known_rotation_offset_gives_that_rotation_error(dataset):
    offset = Rotation.from_rotvec(np.radians(5.0) * np.array([0.0, 0.0, 1.0])).as_matrix()  # about the optical axis
    result, table = _evaluate(dataset, "gt", rotation_offset=offset)
    np.testing.assert_allclose(table.metrics["E_R_deg"], 5.0, atol=1e-4)
    np.testing.assert_allclose(table.metrics["E_t_norm"], 0.0, atol=1e-7)
    assert result["E_P"] == pytest.approx(np.radians(5.0), abs=1e-6)
    assert result["E_R_deg_median"] == pytest.approx(5.0, abs=1e-4)


def test_a_known_translation_offset_gives_that_normalised_error(dataset):
    result, table = _evaluate(dataset, "gt", scale=1.05)  # 5 % farther along the line of sight
    np.testing.assert_allclose(table.metrics["E_t_norm"], 0.05, atol=1e-7)
    np.testing.assert_allclose(table.metrics["E_R_deg"], 0.0, atol=1e-4)
    assert result["E_t_norm"] == pytest.approx(0.05, abs=1e-7)


def _moving_target(folder: Path, n: int) -> Sequence:
    """`n` blob frames of a target crossing the image left to right while turning, written as PNG files."""
    folder.mkdir(parents=True, exist_ok=True)
    frames = []
    for i in range(n):
        q = matrix_to_quat(Rotation.from_euler("xyz", [20 + 2 * i, 30 - 3 * i, 10 + i], degrees=True).as_matrix())
        t = np.array([-1.2 + 2.4 * i / (n - 1), 0.2 - 0.4 * i / (n - 1), 6.0])
        uv = project(POINTS, quat_to_matrix(q), t, CAMERA)
        path = folder / f"{i:04d}.png"
        cv2.imwrite(str(path), cv2.cvtColor(render(uv), cv2.COLOR_RGB2BGR))
        frames.append(Frame(image=path, index=i, q=q, t=t, keypoints_2d=uv, visibility=np.ones(len(uv), bool),
                            bbox=bbox_from_points(uv, CAMERA.width, CAMERA.height)))
    return Sequence(id="moving", camera=CAMERA, frames=tuple(frames))


class Counting:
    def __init__(self, source) -> None:
        self.source, self.calls = source, 0

    def __call__(self, frames, crops) -> ModelOutput:
        self.calls += 1
        return self.source(frames, crops)


def test_tracking_crops_follow_a_moving_target_from_the_images(tmp_path):
    cfg = load_config("tiny_cpu")
    estimator = PoseEstimator(TorchNetwork(BlobKeypoints(len(POINTS)), "fp32"), cfg, KEYPOINTS)
    sequence = _moving_target(tmp_path / "frames", 14)
    spec = CropSpec.of(cfg.data)
    source = Counting(ModelKeypoints(estimator, FrameReader(sequence)))
    pred = predict_sequence(sequence, source, spec, cfg.data.clip_len, POINTS, "tracking")
    windows = -(-14 // cfg.data.clip_len)
    assert source.calls == windows + 1  # a full-frame pass for the first window only
    assert pred.ok.all()
    centres = []
    for frame, crop in zip(sequence.frames, pred.crops, strict=True):
        crop = CropTransform.from_array(crop, spec.size)
        inside = crop.forward(frame.keypoints_2d)
        assert np.all((inside >= 0) & (inside <= spec.size - 1)), f"frame {frame.index}: target left the crop"
        centres.append(crop.inverse(np.array([(spec.size - 1) / 2] * 2)))
        box_centre = (frame.bbox[:2] + frame.bbox[2:]) / 2
        assert np.linalg.norm(centres[-1] - box_centre) < 0.1 * spec.size / crop.scale
    assert np.all(np.diff(np.array(centres)[:, 0]) > 0)  # the crop moves right with the target
    boxed = predict_sequence(sequence, ModelKeypoints(estimator, FrameReader(sequence)), spec, cfg.data.clip_len,
                             POINTS, "gt")
    q_true = np.array([f.q for f in sequence.frames])
    rot = {name: np.degrees(2 * np.arccos(np.clip(np.abs(np.sum(p.q * q_true, 1)), 0, 1)))
           for name, p in (("tracking", pred), ("gt", boxed))}
    assert rot["tracking"].max() < max(0.5, 1.5 * rot["gt"].max())  # as good as crops around the true box


class Failing:
    """Ground-truth keypoints, except on crop passes (not full-frame ones) over the frames `bad`: their
    keypoints all on the crop centre (PnP fails). Records each call as (frames, was it a full-frame pass)."""

    def __init__(self, oracle: Oracle, bad: set[int]) -> None:
        self.oracle, self.bad, self.calls = oracle, bad, []

    def __call__(self, frames, crops) -> ModelOutput:
        camera = self.oracle.sequence.camera
        full = crops[0] == full_frame_crop(camera.width, camera.height, crops[0].size)
        self.calls.append((tuple(frames), full))
        out = self.oracle(frames, crops)
        if not full:
            for i, f in enumerate(frames):
                if f in self.bad:
                    out.coords[i] = 0.0
        return out


def test_tracking_finds_a_lost_target_again_in_the_same_window(dataset):
    sequence = dataset.sequences[0]
    points = dataset.keypoints.points
    w0, w1, w2, w3 = (tuple(range(i * T, (i + 1) * T)) for i in range(4))
    source = Failing(Oracle(sequence, points), bad=set(w1))
    pred = predict_sequence(sequence, source, SPEC, T, points, "tracking")
    # w1's tracked crop loses it; w1 is found again (and fails again here); w2 starts from a full-frame pass.
    assert source.calls[:8] == [(w0, True), (w0, False), (w1, False), (w1, True), (w1, False), (w2, True),
                                (w2, False), (w3, False)]
    assert not pred.ok[T:2 * T].any() and pred.ok[:T].all() and pred.ok[2 * T:].all()
    assert np.isnan(pred.q[T:2 * T]).all() and np.isnan(pred.t[T:2 * T]).all()


def test_a_failed_frame_does_not_steer_the_next_tracking_crops(dataset):
    sequence = dataset.sequences[0]
    points = dataset.keypoints.points
    source = Failing(Oracle(sequence, points), bad={T + 3})  # the last frame of the second window
    pred = predict_sequence(sequence, source, SPEC, T, points, "tracking")
    assert [f for f in range(len(pred.ok)) if not pred.ok[f]] == [T + 3]
    assert sum(full for _, full in source.calls) == 1  # 3 of 4 recovered: tracking goes on without re-detecting
    for f in range(2 * T, 3 * T):  # crops extrapolated from the second window's good frames only
        tracked = CropTransform.from_array(pred.crops[f], SPEC.size)
        truth = crop_from_bbox(sequence.frames[f].bbox, SPEC.size, SPEC.margin)
        assert tracked.scale == pytest.approx(truth.scale, rel=0.15), f
        centre = np.array([(SPEC.size - 1) / 2] * 2)
        assert np.linalg.norm(tracked.inverse(centre) - truth.inverse(centre)) < 0.15 * SPEC.size / truth.scale, f


def test_a_model_trained_on_full_frames_sees_full_frames_in_every_mode(dataset):
    sequence = dataset.sequences[0]
    points = dataset.keypoints.points
    spec = CropSpec(size=128, margin=0.15, full_frames=True)
    for mode in ("gt", "tracking"):
        source = Oracle(sequence, points)
        pred = predict_sequence(sequence, source, spec, T, points, mode)
        assert source.calls == -(-len(sequence.frames) // T)
        assert np.unique(pred.crops, axis=0).shape[0] == 1 and pred.ok.all()


def test_an_unknown_crop_mode_is_rejected(dataset):
    with pytest.raises(ValueError, match="crop mode 'box'"):
        predict_sequence(dataset.sequences[0], Oracle(dataset.sequences[0], dataset.keypoints.points), SPEC, T,
                         dataset.keypoints.points, "box")


def test_an_image_of_another_size_than_the_camera_is_named(dataset):
    sequence = dataset.sequences[0]
    wide = dataclasses.replace(sequence, camera=Camera(K=sequence.camera.K, width=640, height=180))
    network = TorchNetwork(BlobKeypoints(len(dataset.keypoints.points)), "fp32")
    estimator = PoseEstimator(network, load_config("tiny_cpu"), KEYPOINTS)
    with pytest.raises(DatasetError, match=r"000000\.jpg: image is 320x180, camera says 640x180"):
        ModelKeypoints(estimator, FrameReader(wide))([0, 1, 2, 3], [full_frame_crop(640, 180, 128)] * 4)
