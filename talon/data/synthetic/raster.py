"""Z-buffered polygon rasterisation with OpenCV: one `fillConvexPoly` per face into a small scratch box, and
a per-pixel depth test against a "key" that is linear in pixel coordinates.

For a pinhole camera the key is the inverse depth `1/z` (linear in `(u, v)` on a plane); for the orthographic
shadow map it is the height towards the sun. Larger keys are nearer. Pixels follow OpenCV (centres at
integers); polygons are drawn with 4 fractional bits so sub-pixel vertex positions are kept.
"""

from __future__ import annotations

import cv2
import numpy as np

SHIFT = 4  # fractional bits of the fixed-point vertices passed to fillConvexPoly


def rasterize(polys: np.ndarray, planes: np.ndarray, height: int, width: int) -> tuple[np.ndarray, np.ndarray]:
    """Draw faces into a `(height, width)` buffer, keeping the largest key per pixel.

    polys: `(F, P, 2)` convex polygons in buffer pixels (padded by repeated vertices).
    planes: `(F, 3)` key coefficients `(a, b, c)`: key = `a u + b v + c` at buffer pixel `(u, v)`.
    Returns `key (H, W) float32` (-inf where empty) and `face (H, W) int32` (-1 where empty).
    """
    key = np.full((height, width), -np.inf, np.float32)
    face = np.full((height, width), -1, np.int32)
    if len(polys) == 0:
        return key, face
    scratch = np.zeros((height, width), np.uint8)
    us = np.arange(width, dtype=np.float32)
    vs = np.arange(height, dtype=np.float32)
    fixed = np.round(polys * (1 << SHIFT)).astype(np.int32)
    lo = np.floor(polys.min(axis=1)).astype(np.int64)
    hi = np.ceil(polys.max(axis=1)).astype(np.int64)
    x0s, y0s = np.clip(lo[:, 0], 0, width - 1), np.clip(lo[:, 1], 0, height - 1)
    x1s, y1s = np.clip(hi[:, 0], 0, width - 1) + 1, np.clip(hi[:, 1], 0, height - 1) + 1
    inside = (hi[:, 0] >= 0) & (lo[:, 0] < width) & (hi[:, 1] >= 0) & (lo[:, 1] < height)
    planes = planes.astype(np.float32)
    for f in np.flatnonzero(inside):
        x0, y0, x1, y1 = x0s[f], y0s[f], x1s[f], y1s[f]
        box = scratch[y0:y1, x0:x1]
        box[:] = 0
        offset = np.array([x0, y0], np.int32) << SHIFT
        cv2.fillConvexPoly(box, fixed[f] - offset, 1, lineType=cv2.LINE_8, shift=SHIFT)
        a, b, c = planes[f]
        k = a * us[x0:x1][None, :] + (b * vs[y0:y1] + c)[:, None]
        kbox = key[y0:y1, x0:x1]
        nearer = (box != 0) & (k > kbox)
        np.copyto(kbox, k, where=nearer)
        np.copyto(face[y0:y1, x0:x1], f, where=nearer)
    return key, face
