"""Axis-aligned 3D boxes: the 8 corners in binary order (corner `i` takes `hi` on axis `a` where bit `2 - a`
of `i` is set: 0 = (lo, lo, lo), 1 = (lo, lo, hi), ..., 7 = (hi, hi, hi)) and the 12 edges between them."""

from __future__ import annotations

import itertools

import numpy as np

CORNER_BITS = tuple(itertools.product((0, 1), repeat=3))
BOX_EDGES = tuple((i, j) for i in range(8) for j in range(i + 1, 8) if bin(i ^ j).count("1") == 1)


def box_corners(lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Corners `(8, 3)` of the box `[lo, hi]` (each `(3,)`), in `CORNER_BITS` order."""
    lo, hi = np.asarray(lo, np.float64), np.asarray(hi, np.float64)
    return np.array([np.where(np.array(bits, bool), hi, lo) for bits in CORNER_BITS])
