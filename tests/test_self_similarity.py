"""`benchmarks/self_similarity.py`: area-weighted samples, the material-matched Chamfer distance on closed-form
point sets, the search's bound, the legacy target's margin from its one moving keypoint, and the default
target's keypoints against issue 41's criteria. Its `--smoke-test` run is in `test_benchmarks.py`."""

import numpy as np
import pytest
from bench import benchmark
from scipy.spatial.transform import Rotation

from talon.data.synthetic.materials import MATERIALS
from talon.data.synthetic.spacecraft import TANGO_BUS, _Builder, build_spacecraft

ss = benchmark("self_similarity")
QUARTER_Z = Rotation.from_euler("z", 90, degrees=True).as_matrix()


def test_samples_are_spread_by_area_and_keep_their_material():
    b = _Builder()
    b.polygon(np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]]), "mli_gold")  # 1 m^2
    b.polygon(np.array([[0, 0, 5], [2, 0, 5], [2, 2, 5], [0, 2, 5]]), "solar_cell")  # 4 m^2
    b.polygon(np.array([[0, 0, 9], [3, 0, 9], [0, 3, 9]]), "white_paint")  # a padded triangle: 4.5 m^2
    points, label = ss.sample_surface(b.build(), 19_000, np.random.default_rng(0))
    share = np.bincount(label, minlength=6)[[0, 2, 4]] / len(label)
    np.testing.assert_allclose(share, [1 / 9.5, 4 / 9.5, 4.5 / 9.5], atol=0.01)
    assert np.allclose(points[label == 2, 2], 5.0) and np.all(points[label == 2, :2] <= 2.0 + 1e-9)
    tri = points[label == 4]
    assert np.all(tri[:, 0] + tri[:, 1] <= 3.0 + 1e-9) and np.all(tri[:, :2] >= 0)


def test_the_chamfer_distance_of_three_points_and_their_quarter_turn():
    """Rz(90) takes (1,0,0), (0,2,0), (0,0,3) to (0,1,0), (-2,0,0), (0,0,3). Turned to original, nearest:
    1 (to (0,2,0)), sqrt 8 (to (0,2,0)), 0; original to turned: sqrt 2, 1, 0."""
    a = np.array([[1.0, 0, 0], [0, 2, 0], [0, 0, 3]])
    label = np.zeros(3, int)
    expected = ((1 + np.sqrt(8)) / 3 + (np.sqrt(2) + 1) / 3) / 2
    np.testing.assert_allclose(ss.Chamfer(a, label, a, label)(QUARTER_Z[None], np.zeros((1, 3))), [expected])
    # Matched within materials: with (0,2,0) of its own material, (0,1,0) must go to (1,0,0) or (0,0,3).
    split = np.array([0, 1, 0])
    turned_to = (np.sqrt(2) + np.sqrt(8)) / 3  # (0,1,0) -> (1,0,0); (-2,0,0), alone in material 1 -> (0,2,0)
    back = (np.sqrt(2) + np.sqrt(8)) / 3  # (1,0,0) -> (0,1,0); (0,2,0) -> (-2,0,0)
    np.testing.assert_allclose(ss.Chamfer(a, split, a, split)(QUARTER_Z[None], np.zeros((1, 3))),
                               [(turned_to + back) / 2])


def test_the_search_never_takes_a_turn_below_the_bound():
    for rotvec in np.random.default_rng(1).normal(0, 1.5, (200, 3)):
        assert ss._bounded(rotvec).magnitude() >= np.radians(ss.MIN_TURN_DEG) - 1e-9
    turns = ss.candidate_turns(100, np.random.default_rng(2))
    assert len(turns) == 109 and np.all(Rotation.from_matrix(turns).magnitude() >= np.radians(45) - 1e-9)


def test_a_cube_has_no_margin_and_the_legacy_target_one_keypoint_wide():
    """A cube's corners are mapped onto themselves by its quarter turn: margin 0. The legacy target's half turn
    about z maps 12 of its 13 keypoints onto others and moves the antenna tip from (0.25, 0.2) to (-0.25, -0.2):
    both directed means are 0.640 / 13 m."""
    turns = ss.candidate_turns(60, np.random.default_rng(0))
    cube = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], float)
    label = np.zeros(8, int)
    assert ss.margin(ss.Chamfer(cube, label, cube, label), np.zeros(3), 3.5, turns, 0.0).distance < 1e-6
    legacy = ss.keypoint_margin(build_spacecraft("legacy"), turns)
    assert legacy.distance == pytest.approx(2 * np.hypot(0.25, 0.2) / 13, rel=1e-3)
    np.testing.assert_allclose(legacy.R, np.diag([-1.0, -1.0, 1.0]), atol=1e-3)


def test_the_default_target_meets_the_keypoint_criteria_of_issue_41():
    craft = build_spacecraft()
    assert len(craft.keypoints) >= 11 and TANGO_BUS[0] / craft.diameter >= 0.4  # the bus: 44 % of the diameter
    # The bus is built first, its faces in the order +x, -x, +y, -y, +z, -z: no two opposite ones alike.
    bus = [MATERIALS[m] for m in craft.mesh.material[:6]]
    assert bus == ["mli_gold", "mli_silver", "white_paint", "mli_silver", "solar_cell", "panel_back"]
    np.testing.assert_allclose(craft.mesh.normals[:6], [[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1],
                                                        [0, 0, -1]], atol=1e-12)
    # Each keypoint is a corner or a tip: a vertex, or the end of a 12 mm feed or antenna.
    gap = np.linalg.norm(craft.keypoints[:, None] - craft.mesh.vertices[None], axis=-1).min(axis=1)
    assert gap.max() <= 0.012 + 1e-9
    # Spread over the whole extent: their box spans 85 % of the craft's along every axis.
    span = np.ptp(craft.keypoints, axis=0) / np.ptp(craft.mesh.vertices, axis=0)
    assert span.min() >= 0.85
    m = ss.keypoint_margin(craft, ss.candidate_turns(300, np.random.default_rng(0)))
    assert m.distance / craft.diameter >= 0.05
