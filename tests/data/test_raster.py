"""The z-buffer rasterisers against hand-made cases: nearer keys win, ties go to the first face, keys follow
their planes, and faces outside the buffer are dropped; the shadow map's coverage rule against the polygon's
geometry; the compiled shading against Lambert + Blinn-Phong computed here."""

import numpy as np
import pytest

from talon.data.synthetic.materials import DIFFUSE, MATERIALS, SHININESS, SPECULAR, crinkle_texture
from talon.data.synthetic.raster import rasterize, rasterize_map
from talon.data.synthetic.render import render
from talon.data.synthetic.shading import Lighting
from talon.data.synthetic.spacecraft import Mesh, Spacecraft
from talon.geometry.camera import Camera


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


@pytest.mark.parametrize("draw", [rasterize, rasterize_map], ids=["camera", "map"])
def test_equal_keys_go_to_the_first_face_and_keys_follow_their_planes(draw):
    polys = np.stack([_square(2, 2, 10), _square(8, 8, 10)])
    _, face = draw(polys, np.array([[0.0, 0.0, 1.0], [0.0, 0.0, 1.0]]), 24, 24)
    assert face[10, 10] == 0
    key, face = draw(polys[:1], np.array([[0.25, -0.5, 3.0]]), 24, 24)
    rows, cols = np.nonzero(face == 0)
    np.testing.assert_allclose(key[rows, cols], 0.25 * cols - 0.5 * rows + 3.0, rtol=1e-6)
    assert rows.min() >= 2 and rows.max() <= 12 and cols.min() >= 2 and cols.max() <= 12


@pytest.mark.parametrize("draw", [rasterize, rasterize_map], ids=["camera", "map"])
def test_faces_outside_the_buffer_and_no_faces_draw_nothing(draw):
    key, face = draw(_square(40, 40, 5)[None], np.array([[0.0, 0.0, 1.0]]), 16, 16)
    assert (face == -1).all() and np.isneginf(key).all()
    key, face = draw(np.zeros((0, 4, 2)), np.zeros((0, 3)), 8, 8)
    assert key.shape == face.shape == (8, 8) and (face == -1).all()


def test_the_map_rasteriser_keeps_the_nearer_key_and_covers_pixel_centres_on_the_edges():
    polys = np.stack([_square(2, 2, 10), _square(8, 8, 10)])
    key, face = rasterize_map(polys, np.array([[0.0, 0.0, 1.0], [0.0, 0.0, 2.0]]), 24, 24)
    assert (face[10, 10], key[10, 10]) == (1, 2.0) and (face[4, 4], key[4, 4]) == (0, 1.0)
    # Pixel centres on the square's edges (2 and 12) are covered, the next ones out are not.
    rows, cols = np.nonzero(face == 0)
    assert (rows.min(), rows.max(), cols.min(), cols.max()) == (2, 12, 2, 12)
    assert face[13, 5] == face[5, 13] == face[1, 5] == -1 and np.isneginf(key[1, 5])


def test_the_map_rasteriser_covers_either_winding_and_draws_a_degenerate_face_as_its_segment():
    square = _square(3.3, 2.6, 7.1)
    _, forward = rasterize_map(square[None], np.array([[0.0, 0.0, 1.0]]), 16, 16)
    _, backward = rasterize_map(square[::-1][None], np.array([[0.0, 0.0, 1.0]]), 16, 16)
    rows, cols = np.nonzero(forward == 0)  # x in [3.3, 10.4], y in [2.6, 9.7], each widened by half a pixel
    assert (forward == backward).all() and rows.size == 64 and set(rows) == set(cols) == set(range(3, 11))
    segment = np.array([[3.0, 5.2], [10.0, 5.2], [10.0, 5.2], [3.0, 5.2]])  # an edge-on face, padded
    _, face = rasterize_map(segment[None], np.array([[0.0, 0.0, 1.0]]), 16, 16)
    rows, cols = np.nonzero(face == 0)
    assert set(rows.tolist()) == {5} and cols.tolist() == list(range(3, 11))


def test_the_map_rasteriser_and_opencv_cover_the_same_pixels_but_along_the_edges():
    """Random convex polygons: every pixel centre more than a pixel inside is covered by both rules, every one
    more than a pixel outside by neither (signed distances to the edges computed here)."""
    rng = np.random.default_rng(0)
    for _ in range(50):
        angles = np.sort(rng.uniform(0, 2 * np.pi, int(rng.integers(3, 8))))
        poly = rng.uniform(12, 20, 2) + rng.uniform(2, 10) * np.stack([np.cos(angles), np.sin(angles)], 1)
        padded = np.concatenate([poly, np.repeat(poly[-1:], 8 - len(poly), axis=0)])[None]
        planes = np.array([[0.0, 0.0, 1.0]])
        ours, theirs = rasterize_map(padded, planes, 32, 32)[1] >= 0, rasterize(padded, planes, 32, 32)[1] >= 0
        v, u = np.mgrid[0:32, 0:32]
        edge = np.roll(poly, -1, axis=0) - poly  # counter-clockwise: the inside is on the left of each edge
        inside = np.min([(e[0] * (v - p[1]) - e[1] * (u - p[0])) / np.hypot(*e)
                         for p, e in zip(poly, edge, strict=True)], axis=0)  # signed distance, > 0 inside
        deep, far = inside > 1.0, inside < -1.0
        assert ours[deep].all() and theirs[deep].all() and not ours[far].any() and not theirs[far].any()


def _plate(material: str) -> Spacecraft:
    """A 1 m square in the body plane z = 0 facing +z, one-sided."""
    vertices = np.array([[-0.5, -0.5, 0.0], [0.5, -0.5, 0.0], [0.5, 0.5, 0.0], [-0.5, 0.5, 0.0]])
    mesh = Mesh(vertices=vertices, faces=np.array([[0, 1, 2, 3]]), normals=np.array([[0.0, 0.0, 1.0]]),
                offsets=np.zeros(1), tangents=np.array([[[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]]),
                origins=vertices[:1], material=np.array([MATERIALS.index(material)]), two_sided=np.zeros(1, bool))
    return Spacecraft(mesh=mesh, keypoints=vertices, names=("a", "b", "c", "d"), diameter=float(np.sqrt(2)))


@pytest.mark.parametrize("material", ["white_paint", "panel_back", "black_anodised"])
def test_a_plain_plate_is_shaded_as_lambert_plus_blinn_phong_computed_here(material):
    """The plate faces the camera 4 m away (body +z towards the camera); the sun comes from over its +x side.
    Every covered pixel: `I (k_d n.L + k_s (n.h)^s) + k_d ambient`, with the view ray through the pixel."""
    craft = _plate(material)
    R, t = np.diag([1.0, -1.0, -1.0]), np.array([0.1, -0.05, 4.0])  # body +z -> camera -z
    camera = Camera(K=np.array([[80.0, 0.0, 31.5], [0.0, 80.0, 31.5], [0.0, 0.0, 1.0]]), width=64, height=64)
    sun = np.array([0.6, 0.0, -0.8])
    lighting = Lighting(sun=sun, intensity=1.5, ambient=np.array([0.02, 0.03, 0.04]))
    layer = render(craft, crinkle_texture(), R, t, camera, lighting)
    rows, cols = np.nonzero(layer.mask)
    assert rows.size > 300
    u, v = cols + layer.x0, rows + layer.y0
    ray = np.stack([(u - 31.5) / 80.0, (v - 31.5) / 80.0, np.ones_like(u, float)], 1)
    view = -ray / np.linalg.norm(ray, axis=1, keepdims=True)
    n = R @ np.array([0.0, 0.0, 1.0])
    half = (view + sun) / np.linalg.norm(view + sun, axis=1, keepdims=True)
    m = MATERIALS.index(material)
    glint = np.clip(half @ n, 0, 1) ** float(SHININESS[m])
    expected = 1.5 * (DIFFUSE[m] * (n @ sun) + SPECULAR[m] * glint[:, None]) + DIFFUSE[m] * lighting.ambient
    np.testing.assert_allclose(layer.radiance[rows, cols], expected, rtol=1e-4, atol=1e-6)
    assert (layer.radiance[~layer.mask] == 0).all()
    np.testing.assert_allclose(layer.normals[rows, cols], np.broadcast_to(n, (rows.size, 3)), atol=1e-6)
