"""The near-symmetry read-out of an evaluation: how many frames a model put nearer the target's best-matching
turn than the true pose.

The turn is the one that maps the keypoint model, as an unlabelled set, nearest onto itself over turns of at
least `talon.geometry.turns.MIN_TURN_DEG` (`keypoint_margin`): `R_g (3, 3)` in the body frame, so the turned
pose of a frame is `R_gt R_g` (its keypoints land nearly where the true pose's do). A frame is nearer the turn
when its predicted rotation's angle to `R_gt R_g` is smaller than to `R_gt`. Of uniformly random predictions
exactly half are (`R -> R_gt R^T R_gt R_g` is a measure-preserving isometry of SO(3) that swaps the two poses),
so `CHANCE` is the level a model that knows nothing reaches; a model that confuses the turn goes above it.
Failed frames (no pose) are left out and counted. `E_R_deg_up_to_turn` is the rotation error against the nearer
of the two poses.
"""

from __future__ import annotations

import numpy as np

from talon.geometry.metrics import equivalent_poses
from talon.geometry.turns import keypoint_margin

CHANCE = 0.5


def near_turn(points: np.ndarray, diameter: float, q_gt: np.ndarray, q: np.ndarray, ok: np.ndarray) -> dict:
    """The read-out (module docstring) of predictions `q (N, 4)` against labels `q_gt (N, 4)` (xyzw), `ok (N,)`
    marking the frames with a pose, for the keypoint model `points (K, 3)` (body frame, metres) of a target
    `diameter` metres across: the turn (`turn_deg`, `turn_axis` in the body frame, `keypoint_margin` as a share
    of the diameter), `nearer_turn` (share of the posed frames, None with none), `chance`, the median
    `E_R_deg_up_to_turn`, and `frames` counted."""
    turn = keypoint_margin(points, diameter)
    ok = np.asarray(ok, bool)
    _, angles = equivalent_poses(q_gt[ok], q[ok], np.stack([np.eye(3), turn.R]))  # (n, 2) radians: truth, turn
    nearer = angles[:, 1] < angles[:, 0]
    return {"turn_deg": turn.angle_deg, "turn_axis": [float(v) for v in turn.axis],
            "keypoint_margin": turn.distance / diameter,
            "nearer_turn": float(nearer.mean()) if ok.any() else None, "chance": CHANCE,
            "E_R_deg_up_to_turn_median": float(np.degrees(np.median(angles.min(axis=1)))) if ok.any() else None,
            "frames": int(ok.sum()), "failures": int((~ok).sum())}
