import cv2
import numpy as np
import pytest

from talon.geometry.camera import SPADES_K, Camera, project
from talon.geometry.crop import (
    CropTransform,
    bbox_from_points,
    crop_from_bbox,
    denormalize,
    full_frame_crop,
    jitter_bbox,
    normalize,
    square_crop,
)
from talon.geometry.rotations import random_rotations


def test_forward_inverse_round_trip_and_matrix():
    crop = crop_from_bbox(np.array([100.0, 50.0, 300.0, 200.0]), size=128, margin=0.2)
    uv = np.random.default_rng(0).uniform(0, 1000, (40, 2))
    np.testing.assert_allclose(crop.inverse(crop.forward(uv)), uv, atol=1e-9)
    homog = np.c_[uv, np.ones(len(uv))] @ crop.matrix.T
    np.testing.assert_allclose(homog[:, :2], crop.forward(uv))
    restored = CropTransform.from_array(crop.to_array(), crop.size)
    assert restored == crop


def test_bbox_centre_maps_to_crop_centre_and_side_to_size():
    crop = crop_from_bbox(np.array([100.0, 50.0, 300.0, 200.0]), size=64, margin=0.0)
    np.testing.assert_allclose(crop.forward(np.array([200.0, 125.0])), [31.5, 31.5])
    assert crop.scale == pytest.approx(64 / 200)


def test_crop_edges_follow_pixel_centre_convention():
    # A box covering pixels 10..19 (edges 9.5..19.5 in pixel coordinates) maps onto crop pixels 0..S-1.
    crop = square_crop(np.array([14.5, 14.5]), side=10, size=10)
    np.testing.assert_allclose(crop.forward(np.array([[10.0, 10.0], [19.0, 19.0]])), [[0, 0], [9, 9]], atol=1e-12)


def test_crop_intrinsics_project_like_the_crop_of_the_projection():
    cam = Camera(K=SPADES_K, width=1280, height=720)
    rng = np.random.default_rng(3)
    pts, R, t = rng.uniform(-1, 1, (20, 3)), random_rotations(1, rng)[0], np.array([0.0, 0.0, 8.0])
    crop = crop_from_bbox(np.array([500.0, 250.0, 800.0, 480.0]), size=256)
    cam_crop = Camera(K=crop.crop_intrinsics(cam.K), width=256, height=256)
    np.testing.assert_allclose(project(pts, R, t, cam_crop), crop.forward(project(pts, R, t, cam)), atol=1e-9)


@pytest.mark.parametrize(("side", "half", "centre"), [(100.0, 8, (640.0, 320.0)),  # no downscale
                                                      (1200.0, 40, (640.0, 320.0)),  # most of the frame
                                                      (300.0, 12, (300.0, 200.0))])  # a window off-centre
def test_warp_moves_a_pixel_where_forward_says(side, half, centre):
    img = np.zeros((720, 1280), np.float32)
    cx, cy = int(centre[0]) - 40, int(centre[1]) - 20  # the blob's centre pixel edge, away from the crop's centre
    img[cy - half:cy + half, cx - half:cx + half] = 1.0  # centred on pixel (cx - 0.5, cy - 0.5)
    crop = square_crop(np.array(centre), side=side, size=64)
    out = crop.warp(img)
    ys, xs = np.nonzero(out > 0)
    w = out[ys, xs]
    centroid = np.array([np.sum(xs * w), np.sum(ys * w)]) / w.sum()
    want = crop.forward(np.array([cx - 0.5, cy - 0.5]))
    np.testing.assert_allclose(centroid, want, atol=0.15)  # a half-pixel slip fails


def test_a_downscaled_window_matches_the_whole_frame_shrunk_first():
    """The window-only shrink against the reference: the whole frame area-resized by `2 s`, then warped."""
    yy, xx = np.mgrid[0:720, 0:1280].astype(np.float32)
    img = 0.5 + 0.25 * np.sin(xx / 23.0) + 0.25 * np.cos(yy / 17.0)  # smooth, so both resamplings agree closely
    crop = square_crop(np.array([900.0, 260.0]), side=320.0, size=64)
    s = crop.scale
    small = cv2.resize(img, (round(1280 * 2 * s), round(720 * 2 * s)), interpolation=cv2.INTER_AREA)
    sx, sy = small.shape[1] / 1280, small.shape[0] / 720
    pre = np.array([[sx, 0.0, 0.5 * sx - 0.5], [0.0, sy, 0.5 * sy - 0.5], [0.0, 0.0, 1.0]])
    want = cv2.warpAffine(small, (crop.matrix @ np.linalg.inv(pre))[:2], (64, 64), flags=cv2.INTER_LINEAR)
    np.testing.assert_allclose(crop.warp(img), want, atol=0.01)
    assert not crop.warp(img[:, :100]).any()  # a crop wholly outside the frame is black


def test_normalisation_is_dsnt_convention():
    np.testing.assert_allclose(normalize(np.array([0.0, 63.0]), 64), [-1 + 1 / 64, 1 - 1 / 64])
    c = np.linspace(-1, 1, 11)
    np.testing.assert_allclose(normalize(denormalize(c, 64), 64), c)


def test_full_frame_crop_keeps_the_whole_image():
    crop = full_frame_crop(1280, 720, 512)
    corners = crop.forward(np.array([[-0.5, -0.5], [1279.5, 719.5]]))
    assert corners[0, 0] == pytest.approx(-0.5) and corners[1, 0] == pytest.approx(511.5)
    assert 0 < corners[0, 1] < corners[1, 1] < 511.5  # letterboxed vertically


def test_bbox_from_points_and_seeded_jitter():
    uv = np.array([[10.0, 20.0], [50.0, 80.0], [-30.0, 40.0]])
    np.testing.assert_allclose(bbox_from_points(uv, 100, 100), [0, 20, 50, 80])
    np.testing.assert_allclose(bbox_from_points(uv, 100, 100, mask=np.array([1, 1, 0], bool)), [10, 20, 50, 80])
    box = np.array([100.0, 100.0, 200.0, 150.0])
    a = jitter_bbox(box, np.random.default_rng(7), scale=0.1, shift=0.05)
    b = jitter_bbox(box, np.random.default_rng(7), scale=0.1, shift=0.05)
    np.testing.assert_array_equal(a, b)
    w = a[2] - a[0]
    assert 90 <= w <= 110 and abs((a[0] + a[2]) / 2 - 150) <= 5
