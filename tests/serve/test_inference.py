"""The shared inference path without Ray: clip windows, the two-pass crop, padding and windows, self-check."""

from collections import Counter

import numpy as np
import pytest
import torch
from blobs import CAMERA, KEYPOINTS, POINTS, RADIUS, BlobKeypoints, render

from talon.config.schema import load_config
from talon.data.clips import clip_windows
from talon.geometry.camera import project
from talon.geometry.crop import bbox_from_points, crop_from_bbox
from talon.geometry.rotations import quat_to_matrix
from talon.inference import PoseEstimator, TorchNetwork
from talon.inference.source import random_init_checkpoint


@pytest.mark.parametrize(("n", "t"), [(1, 4), (3, 4), (4, 4), (5, 4), (10, 4), (17, 8), (24, 8)])
def test_clip_windows_cover_every_frame_once_with_full_windows(n, t):
    windows = clip_windows(n, t)
    assert all(len(frames) == t and len(counted) == t for frames, counted in windows)
    owned = Counter(f for frames, counted in windows for f, c in zip(frames, counted, strict=True) if c)
    assert owned == Counter(range(n))
    assert windows[-1][0][-1] == n - 1 and len(windows) == -(-n // t)


def test_clip_windows_pad_short_clips_and_shift_the_last_window():
    assert clip_windows(2, 4) == [([0, 1, 1, 1], [True, True, False, False])]
    assert clip_windows(6, 4) == [([0, 1, 2, 3], [True] * 4), ([2, 3, 4, 5], [False, False, True, True])]


def _synthetic_clip(n: int) -> tuple[list[np.ndarray], np.ndarray, np.ndarray, np.ndarray]:
    """`n` frames of known poses whose keypoints are inside the image and well apart: images, q, t, uv."""
    rng = np.random.default_rng(7)
    images, qs, ts, uvs = [], [], [], []
    while len(images) < n:
        q = rng.normal(size=4)
        q = q / np.linalg.norm(q) * np.sign(q[3])
        t = np.array([rng.uniform(-0.8, 0.8), rng.uniform(-0.4, 0.4), rng.uniform(4.5, 6.0)])
        uv = project(POINTS, quat_to_matrix(q), t, CAMERA)
        gaps = np.linalg.norm(uv[:, None] - uv[None], axis=-1) + np.eye(len(uv)) * 1e3
        inside = np.all((uv > 3 * RADIUS) & (uv < [CAMERA.width - 3 * RADIUS, CAMERA.height - 3 * RADIUS]))
        if inside and gaps.min() > 4 * RADIUS:
            images.append(render(uv))
            qs.append(q)
            ts.append(t)
            uvs.append(uv)
    return images, np.array(qs), np.array(ts), np.array(uvs)


def _rotation_errors_deg(q_pred: np.ndarray, q_true: np.ndarray) -> np.ndarray:
    return np.degrees(2 * np.arccos(np.clip(np.abs(np.sum(q_pred * q_true, axis=-1)), 0, 1)))


def test_without_boxes_the_two_pass_crop_recovers_the_pose_about_as_well_as_true_boxes():
    cfg = load_config("tiny_cpu")
    estimator = PoseEstimator(TorchNetwork(BlobKeypoints(len(POINTS)), "fp32"), cfg, KEYPOINTS)
    images, q, t, uv = _synthetic_clip(6)  # more frames than T = 4: two windows
    true_boxes = np.array([bbox_from_points(p, CAMERA.width, CAMERA.height) for p in uv])
    boxed = estimator.estimate_sync(images, CAMERA, true_boxes)
    free = estimator.estimate_sync(images, CAMERA)
    for estimate in (boxed, free):
        assert all(p.ok for p in estimate.poses)
    errors = {name: (_rotation_errors_deg(np.array([p.q for p in e.poses]), q),
                     np.linalg.norm(np.array([p.t for p in e.poses]) - t, axis=1) / np.linalg.norm(t, axis=1))
              for name, e in (("boxes", boxed), ("two-pass", free))}
    assert errors["boxes"][0].max() < 0.3 and errors["boxes"][1].max() < 0.01
    assert errors["two-pass"][0].max() < max(0.3, 1.5 * errors["boxes"][0].max())
    assert errors["two-pass"][1].max() < max(0.01, 1.5 * errors["boxes"][1].max())
    # The second pass sees (nearly) the crop the true box gives: same zoom within 10 %, centre within 3 px.
    for crop, box in zip(free.crops, true_boxes, strict=True):
        truth = crop_from_bbox(box, cfg.data.image_size, cfg.data.crop_margin)
        assert crop.scale == pytest.approx(truth.scale, rel=0.1)
        centre = np.array([(cfg.data.image_size - 1) / 2] * 2)
        assert np.linalg.norm(crop.inverse(centre) - truth.inverse(centre)) < 3.0


@pytest.fixture(scope="module")
def random_estimator(tmp_path_factory) -> PoseEstimator:
    folder = random_init_checkpoint(tmp_path_factory.mktemp("random") / "checkpoint", load_config("tiny_cpu"),
                                    KEYPOINTS)
    return PoseEstimator.from_checkpoint(folder)


def _poses(estimate) -> np.ndarray:
    return np.array([p.keypoints_px for p in estimate.poses])


def test_each_frame_gets_the_window_that_owns_it(random_estimator):
    images, _, _, uv = _synthetic_clip(6)
    boxes = np.array([bbox_from_points(p, CAMERA.width, CAMERA.height) for p in uv])
    whole = _poses(random_estimator.estimate_sync(images, CAMERA, boxes))
    assert whole.shape == (6, len(POINTS), 2)
    np.testing.assert_allclose(whole[:4], _poses(random_estimator.estimate_sync(images[:4], CAMERA, boxes[:4])),
                               atol=1e-4)
    np.testing.assert_allclose(whole[4:], _poses(random_estimator.estimate_sync(images[2:], CAMERA, boxes[2:]))[2:],
                               atol=1e-4)
    short = _poses(random_estimator.estimate_sync(images[:2], CAMERA, boxes[:2]))
    padded = _poses(random_estimator.estimate_sync(images[:2] + [images[1]] * 2, CAMERA,
                                                   np.vstack([boxes[:2], boxes[[1, 1]]])))
    assert short.shape[0] == 2
    np.testing.assert_allclose(short, padded[:2], atol=1e-4)


def test_self_check_fails_when_the_model_cannot_run(random_estimator):
    random_estimator.self_check()
    weight = next(p for n, p in random_estimator.network.model.named_parameters() if n.startswith("decoder."))
    saved = weight.detach().clone()
    try:
        with torch.no_grad():
            weight.fill_(float("nan"))
        with pytest.raises(RuntimeError, match="non-finite"):
            random_estimator.self_check()
    finally:
        with torch.no_grad():
            weight.copy_(saved)


@pytest.mark.gpu
def test_a_network_on_the_gpu_answers_as_on_the_cpu(sharp_checkpoint):
    """A GPU replica's estimator (`device='cuda'`, bf16 autocast where the GPU has it) against the CPU's fp32."""
    cpu = PoseEstimator.from_checkpoint(sharp_checkpoint)
    gpu = PoseEstimator.from_checkpoint(sharp_checkpoint, device="cuda")
    assert gpu.network.device.type == "cuda" and next(gpu.network.model.parameters()).is_cuda
    clips = np.random.default_rng(0).integers(0, 256, (2, cpu.clip_len, cpu.size, cpu.size, 3), dtype=np.uint8)
    a, b = cpu.predict(clips), gpu.predict(clips)
    np.testing.assert_allclose(b.coords, a.coords, atol=0.05)
    np.testing.assert_allclose(b.confidence, a.confidence, atol=0.05)
