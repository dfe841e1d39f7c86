"""The near-symmetry read-out of `talon evaluate` (`talon.evaluate.near_turn`) on closed-form predictions: the
legacy target's keypoints, whose best-matching turn is the half turn about its boom axis (body z)."""

import numpy as np
from scipy.spatial.transform import Rotation

from talon.data.synthetic.spacecraft import build_spacecraft
from talon.evaluate.near_turn import CHANCE, near_turn

HALF_TURN_Z = Rotation.from_euler("z", 180, degrees=True)


def test_frames_put_on_the_half_turn_count_as_nearer_it_and_failed_frames_are_left_out():
    """Of 10 posed frames, 6 predicted at the half-turned pose `R_gt Rz(180)` then off by 5 deg, 4 at the true
    pose off by 10 deg; 2 more frames failed. 6 of 10 are nearer the turn; the errors up to the turn are 5 deg
    (6 frames) and 10 deg (4), median 5 deg."""
    craft = build_spacecraft("legacy")
    rng = np.random.default_rng(0)
    gt = Rotation.random(12, random_state=rng)
    off = [Rotation.from_rotvec(np.radians(deg) * v / np.linalg.norm(v))
           for deg, v in zip([5] * 6 + [10] * 4 + [0] * 2, rng.normal(size=(12, 3)), strict=True)]
    pred = [gt[i] * (HALF_TURN_Z if i < 6 else Rotation.identity()) * off[i] for i in range(12)]
    q = np.stack([p.as_quat() for p in pred])
    q[10:] = np.nan  # what a failed frame's pose holds
    ok = np.arange(12) < 10
    out = near_turn(craft.keypoints, craft.diameter, gt.as_quat(), q, ok)
    assert abs(out["turn_deg"] - 180) < 0.1 and abs(abs(out["turn_axis"][2]) - 1) < 1e-3
    assert out["keypoint_margin"] < 0.02  # the legacy target is one keypoint from a symmetry (issue 41: 0.95 %)
    assert out["nearer_turn"] == 0.6 and out["frames"] == 10 and out["failures"] == 2
    assert abs(out["E_R_deg_up_to_turn_median"] - 5.0) < 0.01  # the search refines the turn to about 1e-4 deg


def test_uniformly_random_predictions_sit_at_chance():
    craft = build_spacecraft("legacy")
    n = 20_000
    gt, pred = Rotation.random(n, random_state=1), Rotation.random(n, random_state=2)
    out = near_turn(craft.keypoints, craft.diameter, gt.as_quat(), pred.as_quat(), np.ones(n, bool))
    assert CHANCE == 0.5 and abs(out["nearer_turn"] - CHANCE) < 0.015  # 4 sigma of a binomial share
