"""Keypoint symmetries against the group orders of boxes and the geometry of each permutation."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from talon.geometry.symmetry import axis_rotations, keypoint_symmetries, symmetry_rotations


def _box(half: tuple[float, float, float]) -> np.ndarray:
    return np.array(list(itertools.product((1.0, -1.0), repeat=3))) * np.asarray(half)


def test_the_axis_rotations_are_the_24_proper_rotations_of_the_cube() -> None:
    rotations = axis_rotations()
    assert rotations.shape == (24, 3, 3)
    np.testing.assert_allclose(rotations[0], np.eye(3))
    np.testing.assert_allclose(np.einsum("gij,gkj->gik", rotations, rotations), np.broadcast_to(np.eye(3), (24, 3, 3)),
                               atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(rotations), 1.0)
    assert len({r.tobytes() for r in rotations}) == 24


@pytest.mark.parametrize(("half", "order"), [((1.0, 2.0, 3.0), 4), ((1.0, 2.5, 1.0), 8), ((1.5, 1.5, 1.5), 24)])
def test_box_corners_have_the_box_group_order(half: tuple[float, float, float], order: int) -> None:
    # D2 (three 180-degree turns + identity) for a general box, D4 with a square cross-section, O for a cube.
    perms = keypoint_symmetries(_box(half))
    assert perms.shape == (order, 8)
    np.testing.assert_array_equal(perms[0], np.arange(8))
    assert all(sorted(p) == list(range(8)) for p in perms)


def test_each_permutation_is_the_rotated_model() -> None:
    # Relabelling slot k with keypoint perm[k] must equal rotating the model: R p_k = p_perm[k].
    points = _box((1.0, 2.5, 1.0))
    for perm in keypoint_symmetries(points):
        rotated = [r for r in axis_rotations() if np.allclose(points @ r.T, points[perm])]
        assert len(rotated) == 1


def test_an_asymmetric_model_has_only_the_identity() -> None:
    points = np.vstack([_box((1.0, 2.0, 3.0)), [[0.3, 0.0, 3.5]]])  # a boom off one face breaks D2
    np.testing.assert_array_equal(keypoint_symmetries(points), [np.arange(9)])


def test_a_general_box_has_the_three_half_turns_about_its_axes() -> None:
    # D2 as matrices: the identity and the 180-degree turns about x, y and z.
    rotations = symmetry_rotations(_box((1.0, 2.0, 3.0)))
    want = [np.diag(d) for d in ((1, 1, 1), (1, -1, -1), (-1, 1, -1), (-1, -1, 1))]
    assert rotations.shape == (4, 3, 3)
    np.testing.assert_allclose(rotations[0], np.eye(3))
    assert {r.astype(int).tobytes() for r in rotations} == {w.astype(int).tobytes() for w in want}
