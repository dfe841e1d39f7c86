"""The rotational symmetries of a keypoint model, as permutations of its keypoints.

A box's 8 corners are mapped onto themselves by the box's rotations (4 for three different extents, 8 with
two equal ones, 24 for a cube); a network cannot tell those poses apart from the box alone, so a loss that
names each corner is ambiguous and its minimiser is the corners' mean, the crop centre. `LossConfig.symmetric`
takes the minimum over these permutations instead (the pretraining's canonical box, `talon pretrain`).
"""

from __future__ import annotations

import itertools

import numpy as np


def axis_rotations() -> np.ndarray:
    """The 24 proper rotations that map the body axes onto the body axes (signed permutation matrices of
    determinant +1) `(24, 3, 3)`, the identity first."""
    out = []
    for perm in itertools.permutations(range(3)):
        for signs in itertools.product((1.0, -1.0), repeat=3):
            m = np.zeros((3, 3))
            m[range(3), perm] = signs
            if np.linalg.det(m) > 0:
                out.append(m)
    return np.stack(sorted(out, key=lambda m: -np.trace(m)))


def _symmetric_axis_rotations(points: np.ndarray, tolerance: float) -> list[tuple[np.ndarray, np.ndarray]]:
    """The axis rotations `R (3, 3)` that map `points (K, 3)` onto themselves, each with its permutation `(K,)`
    (`R p_k = p_perm[k]`), the identity first; `tolerance` is relative to the model's extent."""
    points = np.asarray(points, np.float64)
    scale = max(float(np.abs(points).max()), 1e-12)
    out = []
    for rotation in axis_rotations():
        moved = points @ rotation.T  # (K, 3)
        dist = np.linalg.norm(moved[:, None, :] - points[None, :, :], axis=-1) / scale  # (K, K)
        match = dist.argmin(axis=1)
        if np.all(dist[np.arange(len(points)), match] <= tolerance) and len(set(match)) == len(points):
            out.append((rotation, match))
    return out


def keypoint_symmetries(points: np.ndarray, tolerance: float = 1e-6) -> np.ndarray:
    """The permutations `(G, K)` of keypoints `points (K, 3)` (body frame) under the axis rotations that map
    the set onto itself: row `g` lists, for each keypoint `k`, the keypoint that `R_g` carries `k` onto, so a
    target relabelled as `keypoints[..., perm, :]` is the same set seen as the rotated model. Row 0 is the
    identity; an asymmetric model gives only that row. `tolerance` is relative to the model's extent."""
    # (G, K); distinct rotations of a set that spans 3D permute it differently
    return np.stack([perm for _, perm in _symmetric_axis_rotations(points, tolerance)])


def symmetry_rotations(points: np.ndarray, tolerance: float = 1e-6) -> np.ndarray:
    """The rotations `R_g (G, 3, 3)` of `keypoint_symmetries`, identity first: a pose `(R, t)` and `(R R_g, t)`
    put the keypoints in the same places, so a pose is only known up to them."""
    return np.stack([rotation for rotation, _ in _symmetric_axis_rotations(points, tolerance)])
