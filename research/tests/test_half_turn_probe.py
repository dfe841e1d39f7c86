"""`research/half_turn_probe.py`: the side of the half turn on closed-form poses, and its score. Its
`--smoke-test` run is in `test_smoke.py`."""

import half_turn_probe as ht
import numpy as np
import torch
from scipy.spatial.transform import Rotation

from talon.geometry.rotations import matrix_to_quat


def _split(rotations: list[np.ndarray], translations: list[list[float]]):
    q = np.stack([matrix_to_quat(r) for r in rotations])
    return ht.Split(crops=np.zeros((len(q), 1, 1, 3), np.uint8), targets=np.zeros((len(q), 1, 2)), transforms=[],
                    cameras=[], q=q, t=np.array(translations, float))


def test_the_side_flips_under_the_half_turn_about_z_and_is_unclear_seen_along_z():
    half = Rotation.from_euler("z", 180, degrees=True).as_matrix()
    # Body origin 5 m along the camera's -x: the camera sits on the body's +x side (v = -R^T t / |t| = +x);
    # the craft turned half about its z shows the camera its -x side; 5 m ahead along z: v = -z, no x-y side.
    split = _split([np.eye(3), half, np.eye(3)], [[-5.0, 0.0, 0.0], [-5.0, 0.0, 0.0], [0.0, 0.0, 5.0]])
    direction, clear = ht.side_targets(split)
    np.testing.assert_allclose(direction[:2], [[1.0, 0.0], [-1.0, 0.0]], atol=1e-6)
    assert clear.tolist() == [True, True, False]


def test_the_score_counts_clear_frames_within_90_degrees():
    target = np.array([[1.0, 0.0], [0.0, 1.0], [1.0, 0.0], [0.0, -1.0]], np.float32)
    pred = torch.tensor([[0.2, 5.0], [-3.0, -0.1], [-1.0, 0.0], [0.0, -2.0]])  # 87.7 deg, 91.9 deg, unclear, 0
    clear = np.array([True, True, False, True])
    assert ht.right_side(pred, target, clear) == 2 / 3
