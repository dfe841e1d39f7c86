"""Pinhole camera with OpenCV's 5-coefficient distortion `(k1, k2, p1, p2, k3)`.

Pixels follow OpenCV: the centre of pixel (0, 0) is at (0, 0). Pose is body -> camera, `p_cam = R p + t`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from talon.cli.errors import InputError
from talon.storage.files import read_json

# SPADES' camera.json: 1280 x 720, f = 1258.6 px, principal point at the centre, no distortion.
SPADES_K = np.array([[1258.6, 0.0, 640.0], [0.0, 1258.6, 360.0], [0.0, 0.0, 1.0]])


class CameraError(InputError):
    """Intrinsics that cannot be used: non-finite, singular or of the wrong shape."""


@dataclass(frozen=True)
class Camera:
    """Intrinsics `K (3, 3)`, distortion `dist (5,)` and the image size in pixels."""

    K: np.ndarray
    width: int
    height: int
    dist: np.ndarray = field(default_factory=lambda: np.zeros(5))

    def __post_init__(self) -> None:
        K = np.asarray(self.K, dtype=np.float64)
        dist = np.zeros(5)
        given = np.asarray(self.dist, dtype=np.float64).ravel()
        if K.shape != (3, 3):
            raise CameraError(f"camera K: expected shape (3, 3), got {K.shape}")
        if given.size > 5:
            raise CameraError(f"camera dist: at most 5 coefficients (k1, k2, p1, p2, k3), got {given.size}")
        dist[: given.size] = given
        if not np.all(np.isfinite(K)) or not np.all(np.isfinite(dist)):
            raise CameraError("camera K/dist: contains NaN or inf")
        if abs(np.linalg.det(K)) < 1e-12 or K[0, 0] <= 0 or K[1, 1] <= 0:
            raise CameraError(f"camera K: singular or non-positive focal length: {K.tolist()}")
        if int(self.width) <= 0 or int(self.height) <= 0:
            raise CameraError(f"camera size: width and height must be positive, got {self.width}x{self.height}")
        object.__setattr__(self, "K", K)
        object.__setattr__(self, "dist", dist)
        object.__setattr__(self, "width", int(self.width))
        object.__setattr__(self, "height", int(self.height))

    @classmethod
    def from_json(cls, path: str | Path) -> Camera:
        """SPADES / SPARK `camera.json`: `Nu`, `Nv`, `cameraMatrix` (3x3), `distCoeffs`."""
        path = Path(path)
        data = read_json(path, CameraError, "camera file")
        missing = [k for k in ("Nu", "Nv", "cameraMatrix") if k not in data]
        if missing:
            raise CameraError(f"{path}: missing keys {missing}")
        try:
            return cls(K=np.array(data["cameraMatrix"], dtype=np.float64), width=data["Nu"], height=data["Nv"],
                       dist=np.array(data.get("distCoeffs", [0.0] * 5), dtype=np.float64))
        except (CameraError, ValueError, TypeError) as err:
            raise CameraError(f"{path}: {err}") from err

    def to_json(self) -> dict:
        return {"Nu": self.width, "Nv": self.height, "cameraMatrix": self.K.tolist(),
                "distCoeffs": self.dist.tolist()}


def transform(points: np.ndarray, R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Body points `(N, 3)` -> camera frame `(..., N, 3)` for poses `R (..., 3, 3)`, `t (..., 3)`."""
    return np.einsum("...ij,nj->...ni", R, points) + np.asarray(t)[..., None, :]


def distort_normalized(xy: np.ndarray, dist: np.ndarray) -> np.ndarray:
    """Apply OpenCV's radial-tangential model to normalised image coordinates `(..., 2)`."""
    k1, k2, p1, p2, k3 = dist
    x, y = xy[..., 0], xy[..., 1]
    r2 = x * x + y * y
    radial = 1.0 + k1 * r2 + k2 * r2 * r2 + k3 * r2 * r2 * r2
    xd = x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x)
    yd = y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y
    return np.stack([xd, yd], axis=-1)


def project_camera_points(p_cam: np.ndarray, camera: Camera) -> np.ndarray:
    """Camera-frame points `(..., 3)` -> pixels `(..., 2)`, equal to `cv2.projectPoints` with distortion."""
    xy = p_cam[..., :2] / p_cam[..., 2:3]
    xy = distort_normalized(xy, camera.dist)
    K = camera.K
    u = K[0, 0] * xy[..., 0] + K[0, 1] * xy[..., 1] + K[0, 2]
    v = K[1, 1] * xy[..., 1] + K[1, 2]
    return np.stack([u, v], axis=-1)


def project(points: np.ndarray, R: np.ndarray, t: np.ndarray, camera: Camera) -> np.ndarray:
    """Body points `(N, 3)` seen with poses `R (..., 3, 3)`, `t (..., 3)` -> pixels `(..., N, 2)`."""
    return project_camera_points(transform(points, R, t), camera)


def in_image(uv: np.ndarray, camera: Camera) -> np.ndarray:
    """Whether pixels `(..., 2)` lie inside the image (pixel centres from 0 to size - 1, half a pixel margin)."""
    return ((uv[..., 0] >= -0.5) & (uv[..., 0] <= camera.width - 0.5)
            & (uv[..., 1] >= -0.5) & (uv[..., 1] <= camera.height - 0.5))
