"""`OnlineSession` against offline inference: the causal window, the token cache, crops by box, track and
detection. Offline references run `PoseEstimator.predict_keypoints` on explicitly built windows."""

from __future__ import annotations

import numpy as np
import pytest
from blobs import CAMERA, KEYPOINTS, POINTS, BlobKeypoints, render

from talon.config.schema import load_config
from talon.data.formats import read_dataset
from talon.data.formats.base import read_image_rgb
from talon.geometry.camera import project
from talon.geometry.crop import bbox_from_points, crop_from_bbox, full_frame_crop
from talon.geometry.rotations import quat_to_matrix, rotation_angle
from talon.inference import PoseEstimator, TorchNetwork
from talon.inference.online import OnlineSession
from talon.model.pose import to_original_pixels

T = 4  # the tiny preset's clip length


@pytest.fixture(scope="module")
def estimator(sharp_checkpoint) -> PoseEstimator:
    return PoseEstimator.from_checkpoint(sharp_checkpoint)


@pytest.fixture(scope="module")
def frames(tiny_dataset) -> tuple[list[np.ndarray], np.ndarray]:
    seq = read_dataset(tiny_dataset, "spades", "train").sequences[0]
    chosen = seq.frames[:9]
    return [read_image_rgb(f.image, seq.camera) for f in chosen], np.array([f.bbox for f in chosen])


def _causal(i: int) -> list[int]:
    """Frame `i`'s window, oldest first, padded at the front with frame 0 (derived from the docstring's rule)."""
    return [max(0, j) for j in range(i - T + 1, i + 1)]


def test_poses_equal_offline_inference_on_each_causal_window(estimator, frames, tiny_dataset):
    images, boxes = frames
    camera = read_dataset(tiny_dataset, "spades", "train").sequences[0].camera
    session = OnlineSession(estimator, camera)
    crops = [crop_from_bbox(b, estimator.size, estimator.margin) for b in boxes]
    for i, (image, box) in enumerate(zip(images, boxes, strict=True)):
        got = session.push(image, box)
        assert got.index == i and got.crop_source == "box" and got.crop == crops[i]
        window = _causal(i)
        offline = estimator.predict_keypoints([images[j] for j in window], [crops[j] for j in window])
        want = to_original_pixels(offline.coords[-1:], [crops[i]])[0]  # (K, 2) the window's last position
        np.testing.assert_allclose(got.pose.keypoints_px, want, atol=1e-3)
        np.testing.assert_allclose(got.pose.confidence, offline.confidence[-1], atol=1e-4)
    assert len(session.window) == T  # bounded: never more than one window of frames


def test_the_token_cache_gives_the_uncached_keypoints(estimator, frames, tiny_dataset):
    images, boxes = frames
    camera = read_dataset(tiny_dataset, "spades", "train").sequences[0].camera
    cached, uncached = OnlineSession(estimator, camera), OnlineSession(estimator, camera, cache=False)
    assert cached.cache and not uncached.cache and uncached.split is not None  # both decode the last position only
    for image, box in zip(images, boxes, strict=True):
        a, b = cached.push(image, box), uncached.push(image, box)
        # Normalised coordinates within 1e-4 (fp32): pixels scale by side / S.
        tolerance = 1e-4 * a.crop.size / 2 / a.crop.scale
        np.testing.assert_allclose(a.pose.keypoints_px, b.pose.keypoints_px, atol=tolerance)
        assert cached.window[-1].tokens is not None and uncached.window[-1].tokens is None
        assert "prefix" in a.timings and "prefix" not in b.timings  # the uncached window's prefix is in "model"


def _blob_frames(n: int) -> tuple[list[np.ndarray], np.ndarray, np.ndarray]:
    """`n` frames of a slow turn and drift whose blobs stay inside the image and apart (more than 3.8 radii
    between centres): images, true rotations `(n, 3, 3)` and translations `(n, 3)`."""
    start = quat_to_matrix(np.array([0.1713, 0.3523, -0.8855, 0.2499]))
    rotations, ts, images = [], [], []
    for i in range(n):
        turn = quat_to_matrix(np.array([0.0, np.sin(0.015 * i), 0.0, np.cos(0.015 * i)]))  # 0.03 rad per frame
        rotations.append(turn @ start)
        ts.append(np.array([-0.2 + 0.04 * i, 0.0, 5.0]))
        images.append(render(project(POINTS, rotations[-1], ts[-1], CAMERA)))
    return images, np.array(rotations), np.array(ts)


@pytest.fixture(scope="module")
def blob_estimator() -> PoseEstimator:
    return PoseEstimator(TorchNetwork(BlobKeypoints(len(POINTS)), "fp32"), load_config("tiny_cpu"), KEYPOINTS)


def test_without_boxes_the_first_frame_is_detected_and_the_rest_tracked(blob_estimator):
    images, rotations, ts = _blob_frames(7)
    session = OnlineSession(blob_estimator, CAMERA)
    assert session.split is None  # the stand-in network does not split
    answered = [session.push(image) for image in images]
    assert [a.crop_source for a in answered] == ["detect"] + ["track"] * 6
    for a, rotation, t in zip(answered, rotations, ts, strict=True):
        assert a.pose.ok
        assert np.degrees(rotation_angle(quat_to_matrix(a.pose.q), rotation)) < 0.5
        assert np.linalg.norm(a.pose.t - t) / np.linalg.norm(t) < 0.01
    # Frame 1 is cut around frame 0's reprojected box; frame 2 around the box extrapolated from frames 0 and 1:
    # centre 2 c1 - c0, size s1^2 / s0 (constant velocity in centre and log-size).
    box = [bbox_from_points(project(POINTS, quat_to_matrix(a.pose.q), a.pose.t, CAMERA), CAMERA.width,
                            CAMERA.height) for a in answered[:2]]
    first = crop_from_bbox(box[0], blob_estimator.size, blob_estimator.margin)
    assert answered[1].crop.scale == pytest.approx(first.scale, rel=1e-9)
    np.testing.assert_allclose(answered[1].crop.offset, first.offset, atol=1e-6)
    c0, c1 = (box[0][:2] + box[0][2:]) / 2, (box[1][:2] + box[1][2:]) / 2
    s0, s1 = box[0][2:] - box[0][:2], box[1][2:] - box[1][:2]
    centre, size = 2 * c1 - c0, s1**2 / s0
    want = crop_from_bbox(np.concatenate([centre - size / 2, centre + size / 2]), blob_estimator.size,
                          blob_estimator.margin)
    assert answered[2].crop.scale == pytest.approx(want.scale, rel=1e-9)
    np.testing.assert_allclose(answered[2].crop.offset, want.offset, atol=1e-6)


def test_a_lost_track_is_detected_again_in_the_same_frame(blob_estimator):
    images, _, _ = _blob_frames(4)
    session = OnlineSession(blob_estimator, CAMERA)
    session.push(images[0])
    assert session.push(images[1]).crop_source == "track"
    # The target vanishes: the tracked crop finds no keypoint (confidence 0), so the frame is detected again at
    # once, which finds nothing either; its crop replaces the missed one in the window.
    lost = session.push(np.zeros_like(images[2]))
    assert lost.crop_source == "detect" and float(np.mean(lost.pose.confidence)) == 0.0
    assert len(session.window) == 3 and session.window[-1].crop == lost.crop
    # With the track gone, the next frame is found on the full frame again.
    back = session.push(images[3])
    assert back.crop_source == "detect" and back.pose.ok


def test_a_model_trained_on_full_frames_always_sees_the_full_frame(blob_estimator):
    cfg = load_config("tiny_cpu", ["data.crop=full"])
    estimator = PoseEstimator(blob_estimator.network, cfg, KEYPOINTS)
    images, _, _ = _blob_frames(2)
    session = OnlineSession(estimator, CAMERA)
    answered = [session.push(image, np.array([0.0, 0.0, 10.0, 10.0])) for image in images]
    assert [a.crop_source for a in answered] == ["full", "full"]
    assert answered[1].crop == full_frame_crop(CAMERA.width, CAMERA.height, cfg.data.image_size)
