"""Z-buffered polygon rasterisation: the faces are drawn in order with a strict `key > buffer` test against a
"key" that is linear in pixel coordinates (per pixel the largest key, of equal keys the first face). Two
coverage rules: `rasterize` takes OpenCV's (`fillConvexPoly` draws each face into its own box, then one compiled
pass tests depth), for the camera, whose depth decides the labels' visibility; `rasterize_map` tests each pixel
centre against the polygon with its edges moved out by half a pixel, in one compiled pass, for maps that only
shading reads (the shadow map): it covers what `fillConvexPoly` covers but for some pixels along the edges.

For a pinhole camera the key is the inverse depth `1/z` (linear in `(u, v)` on a plane); for the orthographic
shadow map it is the height towards the sun. Larger keys are nearer. Pixels follow OpenCV (centres at
integers); polygons are drawn with 4 fractional bits so sub-pixel vertex positions are kept.

Why a hand-written loop (numba): no library rasterises and z-buffers this model on the CPU at this size for
less than its Python and numpy overhead (OpenGL needs a display or an EGL device; numpy's scatter with
`ufunc.at` over every covered pixel was most of a frame's raster time, and one `fillConvexPoly` call per face
costs a few microseconds of Python each).
"""

from __future__ import annotations

import cv2
import numba
import numpy as np

SHIFT = 4  # fractional bits of the fixed-point vertices passed to fillConvexPoly


def rasterize(polys: np.ndarray, planes: np.ndarray, height: int, width: int) -> tuple[np.ndarray, np.ndarray]:
    """Draw faces into a `(height, width)` buffer, keeping the largest key per pixel.

    polys: `(F, P, 2)` convex polygons in buffer pixels (padded by repeated vertices).
    planes: `(F, 3)` key coefficients `(a, b, c)`: key = `a u + (b v + c)` at buffer pixel `(u, v)`, in float32.
    Returns `key (H, W) float32` (-inf where empty) and `face (H, W) int32` (-1 where empty).
    """
    key = np.full((height, width), -np.inf, np.float32)
    face = np.full((height, width), -1, np.int32)
    if len(polys) == 0:
        return key, face
    lo = np.floor(polys.min(axis=1)).astype(np.int64)  # (F, 2)
    hi = np.ceil(polys.max(axis=1)).astype(np.int64)
    inside = np.flatnonzero((hi[:, 0] >= 0) & (lo[:, 0] < width) & (hi[:, 1] >= 0) & (lo[:, 1] < height))
    if inside.size == 0:
        return key, face
    box0 = np.maximum(lo[inside], 0)  # (F', 2) each face's box: first column and row, width and height
    size = np.minimum(hi[inside], [width - 1, height - 1]) + 1 - box0
    # Every face's coverage into its own box, the boxes back to back in one flat buffer (F', box pixels).
    starts = np.zeros(len(inside) + 1, np.int64)
    np.cumsum(size[:, 0] * size[:, 1], out=starts[1:])
    coverage = np.zeros(int(starts[-1]), np.uint8)
    fixed = np.round(polys[inside] * (1 << SHIFT)).astype(np.int32) - (box0 << SHIFT).astype(np.int32)[:, None]
    for start, w, h, poly in zip(starts[:-1].tolist(), size[:, 0].tolist(), size[:, 1].tolist(), list(fixed),
                                 strict=True):  # positional arguments: the binding parses keywords per call
        cv2.fillConvexPoly(coverage[start:start + w * h].reshape(h, w), poly, 1, cv2.LINE_8, SHIFT)
    _depth_test(coverage, starts, box0, size, np.ascontiguousarray(planes[inside], np.float32),
                inside.astype(np.int32), key, face)
    return key, face


@numba.njit(cache=True, nogil=True)
def _depth_test(coverage: np.ndarray, starts: np.ndarray, box0: np.ndarray, size: np.ndarray, planes: np.ndarray,
                ids: np.ndarray, key: np.ndarray, face: np.ndarray) -> None:
    """Draw face `j`'s covered pixels (`coverage[starts[j]:starts[j + 1]]`, its box at `box0[j]` of `size[j]`)
    in order, where its key `a u + (b v + c)` (float32, as numpy evaluates it) is strictly larger than the
    buffer's: `key`, `face` (as `ids[j]`) updated in place. NaN and -inf keys never pass the test."""
    for j in range(ids.shape[0]):
        a, b, c = planes[j, 0], planes[j, 1], planes[j, 2]
        x0, y0, w = box0[j, 0], box0[j, 1], size[j, 0]
        start = starts[j]
        for p in range(starts[j + 1] - start):
            if coverage[start + p]:
                v, u = y0 + p // w, x0 + p % w
                k = a * np.float32(u) + (b * np.float32(v) + c)
                if k > key[v, u]:
                    key[v, u] = k
                    face[v, u] = ids[j]


def rasterize_map(polys: np.ndarray, planes: np.ndarray, height: int, width: int) -> tuple[np.ndarray, np.ndarray]:
    """`rasterize`, with a pixel covered where its centre lies in the polygon whose edges are each moved out by
    half a pixel along their minor axis (what a line drawn along the edge covers, as `fillConvexPoly` draws
    its outline), either winding; degenerate polygons (segments, points) cover the pixels along them."""
    key = np.full((height, width), -np.inf, np.float32)
    face = np.full((height, width), -1, np.int32)
    _draw_widened(np.ascontiguousarray(polys, np.float64), np.ascontiguousarray(planes, np.float32), key, face)
    return key, face


@numba.njit(cache=True, nogil=True)
def _draw_widened(polys: np.ndarray, planes: np.ndarray, key: np.ndarray, face: np.ndarray) -> None:
    """`rasterize_map`'s loop: faces in order, over each face's box clipped to the buffer."""
    height, width = key.shape
    n = polys.shape[1]
    for f in range(polys.shape[0]):
        xs, ys = polys[f, :, 0], polys[f, :, 1]
        x0, x1 = max(int(np.floor(xs.min())), 0), min(int(np.ceil(xs.max())), width - 1)
        y0, y1 = max(int(np.floor(ys.min())), 0), min(int(np.ceil(ys.max())), height - 1)
        if x1 < x0 or y1 < y0:
            continue
        area = 0.0  # twice the signed area: its sign is the winding
        for e in range(n):
            area += xs[e] * ys[(e + 1) % n] - xs[(e + 1) % n] * ys[e]
        sign = 1.0 if area >= 0 else -1.0
        a, b, c = planes[f, 0], planes[f, 1], planes[f, 2]
        for v in range(y0, y1 + 1):
            # Each edge's half-plane `sign (ex (v - y_e) - ey (u - x_e)) >= -max(|ex|, |ey|) / 2` bounds this row's
            # span of u on one side (or keeps or drops the whole row where the edge runs along u).
            lo, hi = float(x0), float(x1)
            for e in range(n):
                ex, ey = xs[(e + 1) % n] - xs[e], ys[(e + 1) % n] - ys[e]
                slope, rest = -sign * ey, sign * (ex * (v - ys[e]) + ey * xs[e]) + 0.5 * max(abs(ex), abs(ey))
                if slope > 0:
                    lo = max(lo, -rest / slope)
                elif slope < 0:
                    hi = min(hi, -rest / slope)
                elif rest < 0:
                    hi = lo - 1.0
            for u in range(int(np.ceil(lo)), int(np.floor(hi)) + 1):
                k = a * np.float32(u) + (b * np.float32(v) + c)
                if k > key[v, u]:
                    key[v, u] = k
                    face[v, u] = f
