"""Label heatmaps of a synthetic clip through DSNT and pose recovery give back the label pose."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from talon.geometry.camera import Camera, project
from talon.geometry.crop import bbox_from_points, crop_from_bbox, normalize
from talon.geometry.rotations import matrix_to_quat, quat_angle
from talon.model.dsnt import dsnt, mass_near
from talon.model.losses import gaussian_log_heatmaps
from talon.model.pose import recover_poses

S = 128  # crop size; heatmaps are S / 2


@pytest.fixture
def scene() -> dict:
    rng = np.random.default_rng(0)
    camera = Camera(K=np.array([[900.0, 0.0, 512.0], [0.0, 905.0, 380.0], [0.0, 0.0, 1.0]]), width=1024,
                    height=768, dist=np.array([0.02, -0.01, 0.001, -0.0005, 0.0]))
    points = rng.uniform(-0.5, 0.5, size=(11, 3))
    rotations = Rotation.from_rotvec(rng.normal(size=(3, 3))).as_matrix()
    translations = np.array([[0.2, -0.1, 5.0], [-0.3, 0.2, 6.5], [0.0, 0.4, 8.0]])
    uv = np.stack([project(points, R, t, camera) for R, t in zip(rotations, translations, strict=True)])  # (T, K, 2)
    crops = [crop_from_bbox(bbox_from_points(f, camera.width, camera.height), S, margin=0.3) for f in uv]
    labels = np.stack([normalize(c.forward(f), S) for c, f in zip(crops, uv, strict=True)])  # (T, K, 2) in [-1, 1]
    return dict(camera=camera, points=points, R=rotations, t=translations, crops=crops, labels=labels, uv=uv)


def test_label_heatmaps_through_dsnt_and_pnp_recover_the_label_pose(scene: dict) -> None:
    labels = torch.tensor(scene["labels"], dtype=torch.float32)[None]  # (1, T, K, 2)
    logits = gaussian_log_heatmaps(labels, S // 2, S // 2, sigma_px=2.0, sharpen=1.5)
    probs, coords = dsnt(logits)
    confidence = mass_near(probs, coords)
    assert confidence.min() > 0.75  # continuous value 1 - exp(-3^2 / (2 * 2^2 / 1.5)) = 0.82
    poses = recover_poses(coords, scene["crops"], scene["camera"], scene["points"], confidence=confidence)
    assert len(poses) == 3
    for pose, R, t, uv in zip(poses, scene["R"], scene["t"], scene["uv"], strict=True):
        assert pose.ok and pose.used.all()
        assert np.abs(pose.keypoints_px - uv).max() < 1e-2
        assert np.linalg.norm(pose.t - t) / np.linalg.norm(t) < 1e-3
        assert quat_angle(pose.q, matrix_to_quat(R)) < 1e-3
        assert pose.reprojection_error_px < 1e-2


def test_mismatched_inputs_are_named(scene: dict) -> None:
    with pytest.raises(ValueError, match=r"keypoints_3d: expected \(11, 3\)"):
        recover_poses(scene["labels"], scene["crops"], scene["camera"], scene["points"][:5])
    with pytest.raises(ValueError, match="crops: 2 crop transforms for 3 frames"):
        recover_poses(scene["labels"], scene["crops"][:2], scene["camera"], scene["points"])
