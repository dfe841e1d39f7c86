"""`benchmarks/self_similarity.py`: area-weighted samples and the default target's keypoints against issue 41's
criteria (the margin's search is `talon.geometry.turns`, tested in `tests/geometry/test_turns.py`). Its
`--smoke-test` run is in `test_benchmarks.py`."""

import numpy as np
from bench import benchmark

from talon.data.synthetic.materials import MATERIALS
from talon.data.synthetic.spacecraft import TANGO_BUS, _Builder, build_spacecraft
from talon.geometry.turns import candidate_turns, keypoint_margin

ss = benchmark("self_similarity")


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
    m = keypoint_margin(craft.keypoints, craft.diameter, candidate_turns(300, 0))
    assert m.distance / craft.diameter >= 0.05
