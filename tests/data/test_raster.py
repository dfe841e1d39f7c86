"""The z-buffer rasteriser against hand-made cases: nearer keys win, ties go to the first face, keys follow
their planes, and faces outside the buffer are dropped."""

import numpy as np

from talon.data.synthetic.raster import rasterize


def _square(x0: float, y0: float, side: float) -> np.ndarray:
    return np.array([[x0, y0], [x0 + side, y0], [x0 + side, y0 + side], [x0, y0 + side]])


def test_the_nearer_face_wins_where_two_overlap():
    polys = np.stack([_square(2, 2, 10), _square(8, 8, 10)])  # overlap: pixels 8..12 on both axes
    key, face = rasterize(polys, np.array([[0.0, 0.0, 1.0], [0.0, 0.0, 2.0]]), 24, 24)
    assert (face[10, 10], key[10, 10]) == (1, 2.0)
    assert (face[4, 4], key[4, 4]) == (0, 1.0) and (face[16, 16], key[16, 16]) == (1, 2.0)
    assert (face[0, 0], key[0, 0]) == (-1, -np.inf) and (face[22, 3], key[22, 3]) == (-1, -np.inf)
    # Drawn the other way round, the nearer face (now face 0) still wins the overlap.
    _, swapped = rasterize(polys[::-1], np.array([[0.0, 0.0, 2.0], [0.0, 0.0, 1.0]]), 24, 24)
    assert swapped[10, 10] == 0


def test_equal_keys_go_to_the_first_face_and_keys_follow_their_planes():
    polys = np.stack([_square(2, 2, 10), _square(8, 8, 10)])
    _, face = rasterize(polys, np.array([[0.0, 0.0, 1.0], [0.0, 0.0, 1.0]]), 24, 24)
    assert face[10, 10] == 0
    plane = np.array([[0.25, -0.5, 3.0]])
    key, face = rasterize(polys[:1], plane, 24, 24)
    rows, cols = np.nonzero(face == 0)
    np.testing.assert_allclose(key[rows, cols], 0.25 * cols - 0.5 * rows + 3.0, rtol=1e-6)
    assert rows.min() >= 2 and rows.max() <= 12 and cols.min() >= 2 and cols.max() <= 12


def test_faces_outside_the_buffer_and_no_faces_draw_nothing():
    key, face = rasterize(_square(40, 40, 5)[None], np.array([[0.0, 0.0, 1.0]]), 16, 16)
    assert (face == -1).all() and np.isneginf(key).all()
    key, face = rasterize(np.zeros((0, 4, 2)), np.zeros((0, 3)), 8, 8)
    assert key.shape == face.shape == (8, 8) and (face == -1).all()
