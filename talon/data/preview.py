"""A contact sheet of labelled frames (keypoints, box) so a person can check a dataset at a glance."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from talon.data.formats.base import Dataset, Frame, read_image_rgb
from talon.geometry.metrics import DEPTH_BINS, depth_bins
from talon.io import atomic_write_bytes

VISIBLE = (60, 220, 60)
HIDDEN = (40, 40, 230)
BOX = (230, 180, 40)


def draw_labels(image: np.ndarray, frame: Frame, caption: str) -> np.ndarray:
    """Draw the frame's keypoints (green visible, red hidden) and box on a BGR image copy."""
    out = image.copy()
    scale = max(1, round(out.shape[1] / 640))
    x0, y0, x1, y1 = frame.bbox.round().astype(int)
    cv2.rectangle(out, (x0, y0), (x1, y1), BOX, scale)
    for (u, v), vis in zip(frame.keypoints_2d, frame.visibility, strict=True):
        if np.isfinite(u) and np.isfinite(v):
            cv2.circle(out, (int(round(u)), int(round(v))), 4 * scale, VISIBLE if vis else HIDDEN, -1)
    cv2.putText(out, caption, (10, 30 * scale), cv2.FONT_HERSHEY_SIMPLEX, 0.8 * scale, (255, 255, 255), scale)
    return out


def contact_sheet(ds: Dataset, path: Path, per_bin: int = 2, tile_width: int = 480) -> Path:
    """Save a PNG grid: `per_bin` frames from each of the near, medium and far depth bins."""
    frames = [f for s in ds.sequences for f in s.frames]
    bins = depth_bins(np.array([f.t[2] for f in frames]))
    rng = np.random.default_rng(0)
    rows = []
    for b, name in enumerate(DEPTH_BINS):
        idx = np.flatnonzero(bins == b)
        picks = rng.choice(idx, size=min(per_bin, idx.size), replace=False) if idx.size else []
        tiles = []
        for i in sorted(picks):
            f = frames[i]
            img = cv2.cvtColor(read_image_rgb(f.image), cv2.COLOR_RGB2BGR)
            tile = draw_labels(img, f, f"{name} {f.t[2]:.1f} m")
            h = round(tile.shape[0] * tile_width / tile.shape[1])
            tiles.append(cv2.resize(tile, (tile_width, h), interpolation=cv2.INTER_AREA))
        if tiles:
            while len(tiles) < per_bin:
                tiles.append(np.zeros_like(tiles[0]))
            rows.append(np.hstack(tiles))
    sheet = np.vstack(rows)
    ok, buf = cv2.imencode(".png", sheet)
    if not ok:
        raise RuntimeError(f"{path}: PNG encoding failed")
    atomic_write_bytes(path, buf.tobytes())
    return path
