"""`talon.geometry.turns`: the label-matched Chamfer distance on closed-form point sets, the search's bound, a
cube's zero margin and the legacy target's margin from its one moving keypoint."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from talon.data.synthetic.spacecraft import build_spacecraft
from talon.geometry.turns import MIN_TURN_DEG, Chamfer, _bounded, candidate_turns, keypoint_margin, margin

QUARTER_Z = Rotation.from_euler("z", 90, degrees=True).as_matrix()


def test_the_chamfer_distance_of_three_points_and_their_quarter_turn():
    """Rz(90) takes (1,0,0), (0,2,0), (0,0,3) to (0,1,0), (-2,0,0), (0,0,3). Turned to original, nearest:
    1 (to (0,2,0)), sqrt 8 (to (0,2,0)), 0; original to turned: sqrt 2, 1, 0."""
    a = np.array([[1.0, 0, 0], [0, 2, 0], [0, 0, 3]])
    label = np.zeros(3, int)
    expected = ((1 + np.sqrt(8)) / 3 + (np.sqrt(2) + 1) / 3) / 2
    np.testing.assert_allclose(Chamfer(a, label, a, label)(QUARTER_Z[None], np.zeros((1, 3))), [expected])
    # Matched within materials: with (0,2,0) of its own material, (0,1,0) must go to (1,0,0) or (0,0,3).
    split = np.array([0, 1, 0])
    turned_to = (np.sqrt(2) + np.sqrt(8)) / 3  # (0,1,0) -> (1,0,0); (-2,0,0), alone in material 1 -> (0,2,0)
    back = (np.sqrt(2) + np.sqrt(8)) / 3  # (1,0,0) -> (0,1,0); (0,2,0) -> (-2,0,0)
    np.testing.assert_allclose(Chamfer(a, split, a, split)(QUARTER_Z[None], np.zeros((1, 3))),
                               [(turned_to + back) / 2])


def test_the_search_never_takes_a_turn_below_the_bound():
    for rotvec in np.random.default_rng(1).normal(0, 1.5, (200, 3)):
        assert _bounded(rotvec).magnitude() >= np.radians(MIN_TURN_DEG) - 1e-9
    turns = candidate_turns(100, 2)
    assert len(turns) == 109 and np.all(Rotation.from_matrix(turns).magnitude() >= np.radians(45) - 1e-9)


def test_a_cube_has_no_margin_and_the_legacy_target_one_keypoint_wide():
    """A cube's corners are mapped onto themselves by its quarter turn: margin 0. The legacy target's half turn
    about z maps 12 of its 13 keypoints onto others and moves the antenna tip from (0.25, 0.2) to (-0.25, -0.2):
    both directed means are 0.640 / 13 m."""
    turns = candidate_turns(60, 0)
    cube = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], float)
    label = np.zeros(8, int)
    assert margin(Chamfer(cube, label, cube, label), np.zeros(3), 3.5, turns, 0.0).distance < 1e-6
    legacy = keypoint_margin(build_spacecraft("legacy").keypoints, 1.0, turns)
    assert legacy.distance == pytest.approx(2 * np.hypot(0.25, 0.2) / 13, rel=1e-3)
    np.testing.assert_allclose(legacy.R, np.diag([-1.0, -1.0, 1.0]), atol=1e-3)
