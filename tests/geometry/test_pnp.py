import numpy as np
import pytest

from talon.geometry.camera import SPADES_K, Camera, project
from talon.geometry.pnp import solve_pnp
from talon.geometry.rotations import random_rotations

CAM = Camera(K=SPADES_K, width=1280, height=720, dist=np.array([-0.05, 0.01, 0.0, 0.0, 0.0]))
MODEL = np.array([[x, y, z] for x in (-1, 1) for y in (-0.6, 0.6) for z in (-0.4, 0.4)] + [[0, 0, 1.5], [2.5, 0, 0]])


def _poses(n, seed):
    rng = np.random.default_rng(seed)
    R = random_rotations(n, rng)
    t = np.c_[rng.uniform(-1, 1, n), rng.uniform(-0.5, 0.5, n), rng.uniform(8, 30, n)]
    return R, t, rng


@pytest.mark.parametrize("method", ["sqpnp", "epnp"])
def test_exact_correspondences_recover_the_pose(method):
    R, t, _ = _poses(50, 0)
    for Ri, ti in zip(R, t, strict=True):
        res = solve_pnp(MODEL, project(MODEL, Ri, ti, CAM), CAM, method=method)
        assert res.ok
        np.testing.assert_allclose(res.R, Ri, atol=1e-6)
        np.testing.assert_allclose(res.t, ti, rtol=1e-6, atol=1e-6)
        assert res.reprojection_error_px < 1e-6


def test_error_grows_smoothly_with_pixel_noise():
    R, t, rng = _poses(60, 1)
    mean_err = []
    for sigma in (0.25, 1.0, 4.0):
        errs = []
        for Ri, ti in zip(R, t, strict=True):
            uv = project(MODEL, Ri, ti, CAM) + rng.normal(0, sigma, (len(MODEL), 2))
            res = solve_pnp(MODEL, uv, CAM)
            errs.append(np.linalg.norm(res.t - ti) / np.linalg.norm(ti))
        mean_err.append(np.median(errs))
    assert mean_err[0] < mean_err[1] < mean_err[2]
    assert mean_err[0] < 5e-3  # a quarter pixel of noise is a small fraction of range


def test_a_masked_or_non_finite_point_is_left_out():
    R, t, _ = _poses(1, 2)
    uv = project(MODEL, R[0], t[0], CAM)
    uv[0] += 150.0
    uv[1] = np.nan
    mask = np.ones(len(MODEL), bool)
    mask[0] = False
    masked = solve_pnp(MODEL, uv, CAM, mask=mask)
    np.testing.assert_allclose(masked.t, t[0], rtol=1e-6)
    assert masked.ok and not masked.inliers[:2].any() and masked.inliers[2:].all()


@pytest.mark.parametrize(
    "case",
    ["three_points", "nan", "all_masked", "collinear"],
)
def test_degenerate_input_fails_without_raising(case):
    R, t, _ = _poses(1, 3)
    pts, uv, mask = MODEL.copy(), project(MODEL, R[0], t[0], CAM), None
    if case == "three_points":
        pts, uv = pts[:3], uv[:3]
    elif case == "nan":
        uv[:] = np.nan
    elif case == "all_masked":
        mask = np.zeros(len(pts), bool)
    elif case == "collinear":
        pts = np.c_[np.linspace(0, 1, 6), np.zeros(6), np.zeros(6)]
        uv = np.c_[np.linspace(600, 700, 6), np.full(6, 360.0)]
    res = solve_pnp(pts, uv, CAM, mask=mask)  # collinear points leave the rotation about their line free
    assert not res.ok and res.reprojection_error_px == np.inf and not res.inliers.any()
