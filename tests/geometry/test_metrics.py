import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from talon.geometry.metrics import add_accuracy, add_error, depth_bins, frame_metrics, pose_errors, summarize
from talon.geometry.symmetry import symmetry_rotations

IDENTITY = np.array([0.0, 0.0, 0.0, 1.0])


def _qz(deg):
    a = np.radians(deg) / 2
    return np.array([0.0, 0.0, np.sin(a), np.cos(a)])


def test_hand_computed_pose_errors():
    e = pose_errors(IDENTITY, np.array([0, 0, 10.0]), _qz(10), np.array([0, 0.1, 10.0]))
    assert e["E_t"][0] == pytest.approx(0.1)
    assert e["E_t_norm"][0] == pytest.approx(0.01)
    assert e["E_R_deg"][0] == pytest.approx(10.0)
    assert e["E_P"][0] == pytest.approx(np.radians(10) + 0.01)
    assert e["E_P_speedplus"][0] == pytest.approx(e["E_P"][0])


def test_speedplus_zeroes_each_component_below_its_threshold():
    e = pose_errors(IDENTITY, np.array([0, 0, 10.0]), _qz(0.1), np.array([0, 0.05, 10.0]))
    assert e["E_P_speedplus"][0] == pytest.approx(0.005)  # rotation 0.1 deg < 0.169 deg: zeroed
    e = pose_errors(IDENTITY, np.array([0, 0, 10.0]), _qz(1.0), np.array([0, 0.01, 10.0]))
    assert e["E_P_speedplus"][0] == pytest.approx(np.radians(1.0))  # 1e-3 < 2.173e-3: zeroed


def test_add_closed_form():
    pts = np.array([[1.0, 0, 0], [-1.0, 0, 0], [0, 1.0, 0], [0, -1.0, 0]])
    assert add_error(pts, IDENTITY, np.zeros(3) + [0, 0, 5], IDENTITY, np.array([0.3, 0.4, 5]))[0] == pytest.approx(0.5)
    # 180 deg about z flips every point of the unit cross: each moves by 2.
    assert add_error(pts, IDENTITY, np.array([0, 0, 5.0]), _qz(180), np.array([0, 0, 5.0]))[0] == pytest.approx(2.0)


def test_depth_bins_and_add_accuracy_with_failures():
    depth = np.array([1.0, 2.0, 3.9, 4.1, 7.0, 10.0])
    np.testing.assert_array_equal(depth_bins(depth), [0, 0, 0, 1, 1, 2])
    add = np.array([0.0, 0.5, 0.0, 0.0, 0.2, 0.0])
    ok = np.array([True, True, False, True, True, True])
    acc = add_accuracy(add, diameter=1.0, depth=depth, ok=ok)
    assert acc["ADD_0.1d"] == pytest.approx(3 / 6)
    assert acc["ADD_0.1d_near"] == pytest.approx(1 / 3)
    assert acc["ADD_0.1d_medium"] == pytest.approx(1 / 2)
    assert acc["ADD_0.1d_far"] == pytest.approx(1.0)


def test_failed_frames_count_as_the_worst_pose_in_means():
    pts = np.eye(3)
    q_gt = np.tile(IDENTITY, (4, 1))
    t_gt = np.tile([0, 0, 10.0], (4, 1))
    q = np.stack([IDENTITY, _qz(2), _qz(4), _qz(90)])
    ok = np.array([True, True, True, False])
    per = frame_metrics(pts, q_gt, t_gt, q, t_gt, ok)
    assert per["E_R_deg"][3] == 180.0 and per["E_t_norm"][3] == 1.0 and np.isnan(per["ADD"][3])
    assert per["E_P"][3] == pytest.approx(np.pi + 1)
    s = summarize(per, ok, diameter=1.0, depth=t_gt[:, 2], sequences=["a", "a", "b", "b"])
    assert s["E_R_deg"] == pytest.approx((0 + 2 + 4 + 180) / 4) and s["E_R_deg_median"] == pytest.approx(3.0)
    assert s["failures"] == 1 and s["frames"] == 4
    assert s["per_sequence"]["b"]["E_R_deg"] == pytest.approx(92.0)
    assert s["per_sequence"]["b"]["failures"] == 1 and s["per_sequence"]["a"]["failures"] == 0
    assert s["ADD"] == pytest.approx(np.mean(per["ADD"][:3]))


def _z_turn(deg: float) -> np.ndarray:
    a = np.radians(deg)
    return np.array([[np.cos(a), -np.sin(a), 0.0], [np.sin(a), np.cos(a), 0.0], [0.0, 0.0, 1.0]])


def test_a_symmetric_model_is_measured_against_the_nearest_equivalent_pose():
    # A general box: D2 (identity, half-turns about x, y, z). The prediction is the truth turned 180 deg about
    # the body x axis (the same corners), then 10 deg about the camera z axis.
    corners = np.array([[x, y, z] for x in (1.0, -1.0) for y in (2.0, -2.0) for z in (3.0, -3.0)])
    r_gt = Rotation.from_euler("xyz", [20.0, -35.0, 50.0], degrees=True).as_matrix()
    half_x = np.diag([1.0, -1.0, -1.0])
    q_gt = Rotation.from_matrix(r_gt).as_quat()[None]
    t = np.array([[0.5, -0.2, 12.0]])
    same = Rotation.from_matrix(r_gt @ half_x).as_quat()[None]
    off = Rotation.from_matrix(_z_turn(10.0) @ r_gt @ half_x).as_quat()[None]
    ok = np.array([True])
    plain = frame_metrics(corners, q_gt, t, same, t, ok)
    np.testing.assert_allclose(plain["E_R_deg"], 180.0, atol=1e-6)
    assert plain["ADD"][0] > 1.0
    sym = frame_metrics(corners, q_gt, t, same, t, ok, symmetry_rotations(corners))
    np.testing.assert_allclose(sym["E_R_deg"], 0.0, atol=1e-5)
    np.testing.assert_allclose(sym["ADD"], 0.0, atol=1e-9)
    np.testing.assert_allclose(frame_metrics(corners, q_gt, t, off, t, ok, symmetry_rotations(corners))["E_R_deg"],
                               10.0, atol=1e-6)


def test_an_asymmetric_model_keeps_the_labelled_pose():
    points = np.array([[1.0, 2.0, 3.0], [-1.0, 2.0, 3.0], [1.0, -2.0, 3.0], [1.0, 2.0, -3.0], [0.3, 0.0, 3.5]])
    q_gt = np.array([[0.0, 0.0, 0.0, 1.0]])
    flipped = Rotation.from_matrix(np.diag([1.0, -1.0, -1.0])).as_quat()[None]
    t = np.array([[0.0, 0.0, 10.0]])
    got = frame_metrics(points, q_gt, t, flipped, t, np.array([True]), symmetry_rotations(points))
    np.testing.assert_allclose(got["E_R_deg"], 180.0, atol=1e-6)
