"""Pose recovery: predicted DSNT keypoints of crops -> original-image pixels -> PnP, one result per frame.

Numpy-facing (torch tensors are accepted and moved to the CPU). Coordinates go crop-normalised `[-1, 1]`
-> crop pixels (`denormalize` with the crop's size `S`, the model input size) -> original pixels
(`CropTransform.inverse`), and PnP runs there with the original intrinsics and distortion.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from talon.geometry.camera import Camera
from talon.geometry.crop import CropTransform, denormalize
from talon.geometry.pnp import solve_pnp


@dataclass(frozen=True)
class FramePose:
    """One frame: `q (4,)` xyzw and `t (3,)` body -> camera (metres), `keypoints_px (K, 2)` original pixels,
    `confidence (K,)`, `used (K,)` the points PnP kept, RMS `reprojection_error_px`, `ok` if PnP succeeded."""

    q: np.ndarray
    t: np.ndarray
    keypoints_px: np.ndarray
    confidence: np.ndarray
    used: np.ndarray
    reprojection_error_px: float
    ok: bool


def _numpy(x: object) -> np.ndarray:
    if hasattr(x, "detach"):
        x = x.detach().float().cpu().numpy()
    return np.asarray(x, dtype=np.float64)


def to_original_pixels(coords: np.ndarray, crops: Sequence[CropTransform]) -> np.ndarray:
    """Normalised crop coordinates `(F, K, 2)` -> original-image pixels `(F, K, 2)` through each frame's crop."""
    return np.stack([crop.inverse(denormalize(c, crop.size)) for c, crop in zip(coords, crops, strict=True)])


def recover_poses(
    coords: np.ndarray,
    crops: Sequence[CropTransform],
    camera: Camera | Sequence[Camera],
    keypoints_3d: np.ndarray,
    confidence: np.ndarray | None = None,
) -> list[FramePose]:
    """Poses of `F` frames from coords `(F, K, 2)` or `(B, T, K, 2)` (flattened to `F = B T`, clip-major).

    crops: one `CropTransform` per frame; camera: one for all frames or one per frame; keypoints_3d `(K, 3)`
    body frame; confidence `(F, K)` or `(B, T, K)` (ones if absent), reported per keypoint. Every keypoint
    enters PnP (SQPnP, then Levenberg-Marquardt); a frame whose PnP fails gets `ok=False` (never an exception).
    """
    c = _numpy(coords)
    if c.ndim not in (3, 4) or c.shape[-1] != 2:
        raise ValueError(f"coords: expected (F, K, 2) or (B, T, K, 2), got shape {c.shape}")
    c = c.reshape(-1, *c.shape[-2:])
    n_frames, n_kp = c.shape[:2]
    points = _numpy(keypoints_3d)
    if points.shape != (n_kp, 3):
        raise ValueError(f"keypoints_3d: expected ({n_kp}, 3) for {n_kp} predicted keypoints, got {points.shape}")
    if len(crops) != n_frames:
        raise ValueError(f"crops: {len(crops)} crop transforms for {n_frames} frames")
    cameras = [camera] * n_frames if isinstance(camera, Camera) else list(camera)
    if len(cameras) != n_frames:
        raise ValueError(f"camera: {len(cameras)} cameras for {n_frames} frames")
    conf = np.ones((n_frames, n_kp)) if confidence is None else _numpy(confidence).reshape(n_frames, n_kp)
    uv = to_original_pixels(c, crops)
    out = []
    for f in range(n_frames):
        result = solve_pnp(points, uv[f], cameras[f])
        out.append(FramePose(q=result.q, t=result.t, keypoints_px=uv[f], confidence=conf[f], used=result.inliers,
                             reprojection_error_px=result.reprojection_error_px, ok=result.ok))
    return out
