"""The foreign render's lens puts a point where OpenCV projects it with the same coefficients, and its dataset
reads back with that lens: the keypoints a reader derives are the distorted projections of the unchanged poses."""

import cv2
import numpy as np
import pytest
from foreign_render import ForeignRenderError, lens_maps, motion_kernel, write_foreign

from talon.data.formats import read_dataset
from talon.geometry.camera import Camera
from talon.geometry.rotations import quat_to_matrix

DIST = np.array([-0.2, 0.05, 0.001, -0.002, 0.0])


def test_the_lens_moves_a_bright_spot_to_its_distorted_projection():
    camera = Camera(K=np.array([[300.0, 0, 160], [0, 300.0, 90], [0, 0, 1]]), width=320, height=180)
    points = np.array([[0.0, 0.0, 1.0], [0.4, 0.2, 1.0], [-0.45, -0.25, 1.0], [0.3, -0.22, 1.0]])
    pinhole = points[:, :2] / points[:, 2:] * 300.0 + np.array([160.0, 90.0])
    v, u = np.mgrid[0:180, 0:320].astype(np.float64)
    image = np.zeros((180, 320), np.float32)
    for x, y in pinhole:  # a Gaussian spot of sigma 1.5 px at each pinhole projection
        image += np.exp(-((u - x) ** 2 + (v - y) ** 2) / (2 * 1.5**2)).astype(np.float32)
    out = cv2.remap(image, *lens_maps(camera, DIST), cv2.INTER_LINEAR)
    expected, _ = cv2.projectPoints(points, np.zeros(3), np.zeros(3), camera.K, DIST)
    for x, y in expected.reshape(-1, 2):
        window = (np.abs(u - x) < 6) & (np.abs(v - y) < 6)
        weights = out * window
        centroid = np.array([(weights * u).sum(), (weights * v).sum()]) / weights.sum()
        assert np.abs(centroid - (x, y)).max() < 0.2
    assert np.abs(expected.reshape(-1, 2) - pinhole).max() > 5  # the lens moved the outer spots


def test_a_motion_kernel_is_a_normalised_line_of_its_length():
    kernel = motion_kernel(7, 0.0)
    assert kernel.sum() == pytest.approx(1.0) and (kernel[3] > 0).sum() == 7 and (kernel > 0).sum() == 7


def test_the_written_split_reads_back_with_the_lens_and_the_same_poses(tiny_dataset, tmp_path):
    out = write_foreign(tiny_dataset, tmp_path / "foreign", "test", DIST, 5, 1.0, 40, 0, "test")
    foreign, base = read_dataset(out, "spades", "test"), read_dataset(tiny_dataset, "spades", "test")
    assert np.allclose(Camera.from_json(out / "camera.json").dist, DIST)
    points = base.keypoints.points
    for s, t in zip(foreign.sequences, base.sequences, strict=True):
        for a, b in zip(s.frames, t.frames, strict=True):
            assert np.array_equal(a.q, b.q) and np.array_equal(a.t, b.t)
            expected, _ = cv2.projectPoints(points, cv2.Rodrigues(quat_to_matrix(b.q))[0], b.t, s.camera.K, DIST)
            assert np.allclose(a.keypoints_2d, expected.reshape(-1, 2), atol=1e-6)
            assert cv2.imread(str(a.image)).shape == cv2.imread(str(b.image)).shape
    with pytest.raises(ForeignRenderError, match="exists; give a new folder"):
        write_foreign(tiny_dataset, out, "test", DIST, 5, 1.0, 40, 0, "test")
