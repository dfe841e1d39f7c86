"""Pose from 2D-3D keypoint correspondences with OpenCV (SQPnP or EPnP, then Levenberg-Marquardt refinement).

Degenerate input (fewer than 4 usable points, non-finite values, a solver failure) returns `ok=False` and
never raises, so a batch of frames always gets one result per frame.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import cv2
import numpy as np

from talon.geometry.camera import Camera, project
from talon.geometry.rotations import matrix_to_quat

MIN_POINTS = 4
METHODS = {"sqpnp": cv2.SOLVEPNP_SQPNP, "epnp": cv2.SOLVEPNP_EPNP}


@dataclass(frozen=True)
class PnPResult:
    """`R (3, 3)`, `t (3,)` body -> camera; `q` xyzw; `reprojection_error_px` is the RMS over used points."""

    R: np.ndarray
    t: np.ndarray
    ok: bool
    reprojection_error_px: float
    inliers: np.ndarray

    @property
    def q(self) -> np.ndarray:
        return matrix_to_quat(self.R)


def _failure(n: int) -> PnPResult:
    return PnPResult(R=np.eye(3), t=np.zeros(3), ok=False, reprojection_error_px=float("inf"),
                     inliers=np.zeros(n, dtype=bool))


def solve_pnp(
    points_3d: np.ndarray,
    points_2d: np.ndarray,
    camera: Camera,
    mask: np.ndarray | None = None,
    method: Literal["sqpnp", "epnp"] = "sqpnp",
    refine: bool = True,
) -> PnPResult:
    """Solve `min sum || pi(R X_j + t) - x_j ||^2` over the points where `mask` is true.

    points_3d `(N, 3)` body frame (metres), points_2d `(N, 2)` original-image pixels, mask `(N,)` bool.
    """
    X = np.asarray(points_3d, np.float64)
    x = np.asarray(points_2d, np.float64)
    n = len(X)
    use = np.ones(n, bool) if mask is None else np.asarray(mask, bool).copy()
    use &= np.all(np.isfinite(x), axis=1) & np.all(np.isfinite(X), axis=1)
    if use.sum() < MIN_POINTS:
        return _failure(n)
    Xu, xu = X[use], x[use]
    try:
        ok, rvec, tvec = cv2.solvePnP(Xu, xu, camera.K, camera.dist, flags=METHODS[method])
        if not ok:
            return _failure(n)
        if refine:
            rvec, tvec = cv2.solvePnPRefineLM(Xu, xu, camera.K, camera.dist, rvec, tvec)
    except cv2.error:
        return _failure(n)
    R = cv2.Rodrigues(rvec)[0]
    t = tvec.ravel()
    if not (np.all(np.isfinite(R)) and np.all(np.isfinite(t))) or t[2] <= 0:
        return _failure(n)
    residual = project(Xu, R, t, camera) - xu
    rms = float(np.sqrt(np.mean(np.sum(residual**2, axis=1))))
    return PnPResult(R=R, t=t, ok=True, reprojection_error_px=rms, inliers=use)
