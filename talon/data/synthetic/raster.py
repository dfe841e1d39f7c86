"""Z-buffered polygon rasterisation with OpenCV: one `fillConvexPoly` per face into its own box, then one
vectorised depth test over every covered pixel against a "key" that is linear in pixel coordinates (per pixel
the largest key, of equal keys the first face: what drawing the faces in order with a `key > buffer` test
keeps, to the bit; the Python loop holds only the drawing, as per-face numpy calls were most of the cost).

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
    lo = np.floor(polys.min(axis=1)).astype(np.int64) if len(polys) else np.zeros((0, 2), np.int64)
    hi = np.ceil(polys.max(axis=1)).astype(np.int64) if len(polys) else np.zeros((0, 2), np.int64)
    inside = np.flatnonzero((hi[:, 0] >= 0) & (lo[:, 0] < width) & (hi[:, 1] >= 0) & (lo[:, 1] < height))
    if inside.size == 0:
        return key, face
    x0s, y0s = np.clip(lo[inside, 0], 0, width - 1), np.clip(lo[inside, 1], 0, height - 1)
    ws, hs = np.clip(hi[inside, 0], 0, width - 1) + 1 - x0s, np.clip(hi[inside, 1], 0, height - 1) + 1 - y0s
    # Every face's coverage into its own box, the boxes back to back in one flat buffer (F', box pixels).
    starts = np.concatenate([[0], np.cumsum(ws * hs)])
    coverage = np.zeros(int(starts[-1]), np.uint8)
    fixed = np.round(polys[inside] * (1 << SHIFT)).astype(np.int32) - (np.stack([x0s, y0s], 1) << SHIFT)[:, None]
    for j, (start, w, h) in enumerate(zip(starts[:-1].tolist(), ws.tolist(), hs.tolist(), strict=True)):
        cv2.fillConvexPoly(coverage[start:start + w * h].reshape(h, w), fixed[j], 1, lineType=cv2.LINE_8,
                           shift=SHIFT)
    # The covered pixels: their face, buffer pixel and key, evaluated as `a u + (b v + c)` in float32.
    covered = np.flatnonzero(coverage)
    j = np.searchsorted(starts, covered, side="right") - 1
    row, col = np.divmod(covered - starts[j], ws[j])
    u, v = x0s[j] + col, y0s[j] + row
    a, b, c = planes.astype(np.float32)[inside[j]].T
    k = a * u.astype(np.float32) + (b * v.astype(np.float32) + c)
    keep = ~np.isnan(k) & (k > -np.inf)  # what a strict `k > buffer` test (buffer from -inf) would never draw
    pixel, k, f = (v * width + u)[keep], k[keep], inside[j][keep]
    # The largest key per pixel; of equal keys, the first face (as drawing faces in order with `>` keeps).
    np.maximum.at(key.reshape(-1), pixel, k)
    winner = k == key.reshape(-1)[pixel]
    first = np.full(height * width, np.iinfo(np.int32).max, np.int32)
    np.minimum.at(first, pixel[winner], f[winner].astype(np.int32))
    drawn = first < np.iinfo(np.int32).max
    face.reshape(-1)[drawn] = first[drawn]
    return key, face
