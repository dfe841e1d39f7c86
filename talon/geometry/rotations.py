"""Rotations as matrices and scalar-last quaternions `(x, y, z, w)` with `w >= 0` (DESIGN section 3).

Conversions go through scipy's `Rotation`, which uses the same scalar-last order; the dataset readers call the
`from_*` helpers at the edge so no other code sees scalar-first or BOP row-major layouts.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

UNIT_TOLERANCE = 1e-3


def canonical_quat(q: np.ndarray) -> np.ndarray:
    """Normalise `(..., 4)` xyzw quaternions and flip their sign so that `w >= 0`."""
    q = np.asarray(q, dtype=np.float64)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    return np.where(q[..., 3:4] < 0, -q, q)


def quat_to_matrix(q: np.ndarray) -> np.ndarray:
    """`(..., 4)` xyzw -> `(..., 3, 3)` rotation matrices."""
    q = np.asarray(q, dtype=np.float64)
    return Rotation.from_quat(q.reshape(-1, 4)).as_matrix().reshape(*q.shape[:-1], 3, 3)


def matrix_to_quat(R: np.ndarray) -> np.ndarray:
    """`(..., 3, 3)` rotation matrices -> `(..., 4)` canonical xyzw quaternions."""
    R = np.asarray(R, dtype=np.float64)
    q = Rotation.from_matrix(R.reshape(-1, 3, 3)).as_quat()
    return canonical_quat(q).reshape(*R.shape[:-2], 4)


def from_bop(cam_R_m2c: np.ndarray) -> np.ndarray:
    """BOP's `cam_R_m2c`, 9 numbers row-major, -> a `(3, 3)` rotation matrix (model -> camera)."""
    return np.asarray(cam_R_m2c, dtype=np.float64).reshape(3, 3)


def is_unit(q: np.ndarray, tol: float = UNIT_TOLERANCE) -> np.ndarray:
    """Whether each `(..., 4)` quaternion has norm 1 within `tol`."""
    return np.abs(np.linalg.norm(np.asarray(q, dtype=np.float64), axis=-1) - 1.0) <= tol


def quat_angle(q1: np.ndarray, q2: np.ndarray) -> np.ndarray:
    """Geodesic angle in radians between `(..., 4)` quaternions: `2 arccos |<q1, q2>|` (the paper's E_R)."""
    q1 = canonical_quat(q1)
    q2 = canonical_quat(q2)
    dot = np.abs(np.sum(q1 * q2, axis=-1))
    return 2.0 * np.arccos(np.clip(dot, 0.0, 1.0))


def rotation_angle(R1: np.ndarray, R2: np.ndarray) -> np.ndarray:
    """Geodesic angle in radians between `(..., 3, 3)` rotations, `arccos((tr(R1^T R2) - 1) / 2)`."""
    rel = np.einsum("...ji,...jk->...ik", np.asarray(R1, np.float64), np.asarray(R2, np.float64))
    cos = (np.trace(rel, axis1=-2, axis2=-1) - 1.0) / 2.0
    return np.arccos(np.clip(cos, -1.0, 1.0))


def random_rotations(n: int, rng: np.random.Generator) -> np.ndarray:
    """`(n, 3, 3)` rotations drawn uniformly (Haar) with a seeded generator."""
    return Rotation.random(n, random_state=rng).as_matrix()
