import cv2
import numpy as np
import pytest

from talon.geometry.camera import SPADES_K, Camera, CameraError, project
from talon.geometry.rotations import (
    canonical_quat,
    from_bop,
    matrix_to_quat,
    quat_angle,
    quat_to_matrix,
    random_rotations,
    rotation_angle,
)


def test_quaternion_matrix_round_trip_is_canonical():
    rng = np.random.default_rng(0)
    R = random_rotations(200, rng)
    q = matrix_to_quat(R)
    assert np.all(q[:, 3] >= 0)
    np.testing.assert_allclose(np.linalg.norm(q, axis=1), 1.0, atol=1e-12)
    np.testing.assert_allclose(quat_to_matrix(q), R, atol=1e-12)
    np.testing.assert_allclose(canonical_quat(-q), q, atol=1e-12)


def test_known_rotation_about_z():
    a = np.radians(30.0)
    q = np.array([0.0, 0.0, np.sin(a / 2), np.cos(a / 2)])
    expected = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])
    np.testing.assert_allclose(quat_to_matrix(q), expected, atol=1e-12)


def test_bop_conversion():
    q_xyzw = canonical_quat(np.array([0.1, -0.2, 0.3, 0.9]))
    R = quat_to_matrix(q_xyzw)
    np.testing.assert_allclose(from_bop(R.ravel().tolist()), R)  # row-major: first three numbers are row 0


def test_geodesic_angles_agree_and_match_closed_form():
    rng = np.random.default_rng(1)
    R1, R2 = random_rotations(50, rng), random_rotations(50, rng)
    np.testing.assert_allclose(quat_angle(matrix_to_quat(R1), matrix_to_quat(R2)), rotation_angle(R1, R2),
                               atol=1e-6)
    qz = np.array([0.0, 0.0, np.sin(np.radians(45)), np.cos(np.radians(45))])
    assert quat_angle(np.array([0, 0, 0, 1.0]), qz) == pytest.approx(np.pi / 2)


def test_projection_equals_opencv_with_distortion():
    rng = np.random.default_rng(2)
    cam = Camera(K=SPADES_K, width=1280, height=720, dist=np.array([-0.12, 0.05, 1e-3, -2e-3, 0.01]))
    pts = rng.uniform(-1, 1, (30, 3))
    R, t = random_rotations(1, rng)[0], np.array([0.2, -0.1, 6.0])
    ours = project(pts, R, t, cam)
    ref, _ = cv2.projectPoints(pts, cv2.Rodrigues(R)[0], t, cam.K, cam.dist)
    np.testing.assert_allclose(ours, ref.reshape(-1, 2), atol=1e-9)


@pytest.mark.parametrize(
    ("K", "message"),
    [
        (np.full((3, 3), np.nan), "NaN or inf"),
        (np.zeros((3, 3)), "singular"),
        (np.eye(2), "shape"),
    ],
)
def test_bad_intrinsics_are_rejected(K, message):
    with pytest.raises(CameraError, match=message):
        Camera(K=K, width=10, height=10)
