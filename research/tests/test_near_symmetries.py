"""`research/near_symmetries.py`: the legacy target's near-symmetry (the default target has none), rotation
errors folded by it on closed-form poses, and the reading of an evaluation folder. Its `--smoke-test` run is in
`test_smoke.py`."""

import csv
import json

import near_symmetries as ns
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from talon.data.synthetic import SynthConfig, generate
from talon.data.synthetic.spacecraft import build_spacecraft

HALF_TURN_Z = np.diag([-1.0, -1.0, 1.0])


def test_the_legacy_target_is_nearly_symmetric_only_under_the_half_turn_about_its_boom():
    """The half turn about z maps bus corners and wing tips onto each other (the tips' 0.015 m height aside) and
    moves the antenna tip from (0.25, 0.2) to (-0.25, -0.2): 0.640 m, 0.251 of the model's 2.55 m extent."""
    points = build_spacecraft("legacy").keypoints
    np.testing.assert_allclose(ns.symmetry_rotations(points, 0.26), [np.eye(3), HALF_TURN_Z])
    np.testing.assert_allclose(ns.symmetry_rotations(points, 0.24), [np.eye(3)])


def test_no_axis_rotation_maps_the_default_target_near_itself():
    """Every axis rotation moves a keypoint by more than half of their extent (1.84 m): the half turns about z and
    x take the canted wing's tips to y = -1.84, far from any keypoint, and about y they drop from z = +0.71 to
    -0.71, 1.4 m from the nearest."""
    np.testing.assert_allclose(ns.symmetry_rotations(build_spacecraft().keypoints, 0.5), [np.eye(3)])


def test_errors_are_folded_by_the_half_turn_and_a_failed_frame_stays_the_worst():
    q_gt = Rotation.random(4, random_state=1)
    off = Rotation.from_euler("x", 10.0, degrees=True)
    turned = Rotation.from_matrix(HALF_TURN_Z)
    predicted = [q_gt[0] * off,                                       # 10 deg off the label
                 q_gt[1] * turned * off,                              # 10 deg off the half-turned label
                 q_gt[2] * Rotation.from_euler("z", 100.0, degrees=True),  # 100 deg from one, 80 from the other
                 Rotation.identity()]                                 # PnP failed: anything
    q = np.stack([r.as_quat() for r in predicted])
    q[3] = np.nan
    report = ns.symmetry_report(q_gt.as_quat(), q, np.array([True, True, True, False]),
                                np.stack([np.eye(3), HALF_TURN_Z]))
    # Rz(pi) Rx(10 deg) has trace -1: still a half turn against the label
    np.testing.assert_allclose(report.error_deg, [10.0, 180.0, 100.0, 180.0], atol=1e-6)
    np.testing.assert_allclose(report.folded_deg, [10.0, 10.0, 80.0, 180.0], atol=1e-6)
    np.testing.assert_allclose(report.nearest, [1 / 3, 2 / 3])  # of the three successful frames


def test_an_evaluation_folder_is_read_with_its_datasets_keypoints(tmp_path):
    data = generate(tmp_path / "legacy", SynthConfig(target="legacy", sequences=3, frames=1, width=64, height=48),
                    progress=False)
    (tmp_path / "summary.json").write_text(json.dumps({"data": str(data), "format": "spades", "split": "val"}))
    q_gt = Rotation.random(2, random_state=2)
    q = (q_gt * Rotation.from_matrix(HALF_TURN_Z)).as_quat()
    fields = [*(f"q{c}_gt" for c in "xyzw"), *(f"q{c}" for c in "xyzw"), "pnp_ok"]
    with open(tmp_path / "per_frame.csv", "w", newline="") as fh:
        writer = csv.writer(fh)
        writer.writerow(fields)
        writer.writerow([*q_gt[0].as_quat(), *q[0], 1])
        writer.writerow([*q_gt[1].as_quat(), "", "", "", "", 0])  # a failed frame's pose is blank
    report = ns.read_folder(tmp_path)
    np.testing.assert_allclose(report.rotations, [np.eye(3), HALF_TURN_Z])
    np.testing.assert_allclose(report.error_deg, [180.0, 180.0], atol=1e-6)
    np.testing.assert_allclose(report.folded_deg, [0.0, 180.0], atol=1e-6)
    (tmp_path / "per_frame.csv").write_text(",".join(fields) + "\n")
    with pytest.raises(ValueError, match="per_frame.csv: no frames"):
        ns.read_folder(tmp_path)


def test_the_chance_row_is_the_angle_of_a_uniformly_random_rotation():
    """The angle of a uniformly random rotation has density (1 - cos t) / pi on [0, pi]: its median solves
    (t - sin t) / pi = 1/2, t = 132.35 deg, and its mean is pi / 2 + 2 / pi rad = 126.48 deg."""
    random = ns.chance(np.eye(3)[None])
    assert np.median(random.error_deg) == pytest.approx(132.35, abs=0.5)
    assert random.error_deg.mean() == pytest.approx(126.48, abs=0.5)
    np.testing.assert_array_equal(random.folded_deg, random.error_deg)
