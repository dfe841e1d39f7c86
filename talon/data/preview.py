"""Contact sheets a person checks at a glance: labelled frames of a dataset (keypoints, box), and a target's
look from eight sides with its numbered keypoints."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from talon.data.formats.base import Dataset, Frame, read_image_rgb
from talon.data.synthetic.materials import crinkle_texture
from talon.data.synthetic.render import keypoint_visibility, render
from talon.data.synthetic.shading import Lighting
from talon.data.synthetic.spacecraft import Spacecraft
from talon.geometry.camera import Camera, project
from talon.geometry.metrics import DEPTH_BINS, depth_bins
from talon.storage.files import atomic_write_bytes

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
    return _write_png(np.vstack(rows), path)


# Viewing directions (body frame, from the craft towards the camera) with the body axis drawn upwards.
VIEWS = {"+x": ((1, 0, 0), (0, 0, 1)), "-x": ((-1, 0, 0), (0, 0, 1)), "+y": ((0, 1, 0), (0, 0, 1)),
         "-y": ((0, -1, 0), (0, 0, 1)), "+z": ((0, 0, 1), (0, 1, 0)), "-z": ((0, 0, -1), (0, 1, 0)),
         "+x+y+z": ((1, 1, 1), (0, 0, 1)), "-x-y-z": ((-1, -1, -1), (0, 0, 1))}
SHEET_SUN = np.array([-0.4, -0.5, -0.77])  # camera frame, towards the sun: from behind the camera, upper left


def target_sheet(craft: Spacecraft, path: Path, tile: int = 320) -> Path:
    """Save a PNG of the craft seen from each of `VIEWS` (a 2 x 4 grid of `tile`-px squares, the centre of its
    box in the middle, its diameter 70 % of a tile), its keypoints numbered in their order (green visible, red
    hidden)."""
    camera = Camera(K=np.array([[tile, 0.0, tile / 2], [0.0, tile, tile / 2], [0.0, 0.0, 1.0]]), width=tile,
                    height=tile)
    centre = (craft.mesh.vertices.min(axis=0) + craft.mesh.vertices.max(axis=0)) / 2
    lighting = Lighting(sun=SHEET_SUN / np.linalg.norm(SHEET_SUN), intensity=1.5, ambient=np.full(3, 0.05))
    crinkle = crinkle_texture()
    tiles = []
    for name, (towards, up) in VIEWS.items():
        z = -np.asarray(towards, np.float64) / np.linalg.norm(towards)  # the camera looks along -towards
        x = np.cross(z, up)  # image right; image down (y) is then -up, projected
        x /= np.linalg.norm(x)
        R = np.stack([x, np.cross(z, x), z])  # rows: camera axes in the body frame
        t = np.array([0.0, 0.0, craft.diameter / 0.7]) - R @ centre
        layer = render(craft, crinkle, R, t, camera, lighting)
        image = np.zeros((tile, tile, 3), np.float32)
        h, w = layer.mask.shape
        np.copyto(image[layer.y0:layer.y0 + h, layer.x0:layer.x0 + w], layer.radiance, where=layer.mask[:, :, None])
        image = cv2.convertScaleAbs(image * 255.0)
        visible = keypoint_visibility(layer, craft.keypoints, R, t, camera, 0.03 * craft.diameter)
        for k, ((u, v), vis) in enumerate(zip(project(craft.keypoints, R, t, camera), visible, strict=True)):
            colour = VISIBLE if vis else HIDDEN
            cv2.circle(image, (int(round(u)), int(round(v))), 3, colour, -1)
            cv2.putText(image, str(k), (int(round(u)) + 4, int(round(v)) - 4), cv2.FONT_HERSHEY_SIMPLEX, 0.4, colour)
        cv2.putText(image, f"from {name}", (8, 20), cv2.FONT_HERSHEY_SIMPLEX, 0.55, (255, 255, 255), 1)
        tiles.append(image)
    return _write_png(np.vstack([np.hstack(tiles[:4]), np.hstack(tiles[4:])]), path)


def _write_png(image: np.ndarray, path: Path) -> Path:
    ok, buf = cv2.imencode(".png", image)
    if not ok:
        raise RuntimeError(f"{path}: PNG encoding failed")
    atomic_write_bytes(path, buf.tobytes())
    return path
