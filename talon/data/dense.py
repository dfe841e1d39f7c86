"""Dense labels: a vector per pixel and the spacecraft's coverage, stored as a 4-channel image.

The view-determined pretraining objective (`model.dense_head`): unlike the corners of a box, what each pixel
shows is fixed by the image and the craft alone, and it is local, so every patch token has to describe its own
piece of the surface. The vector is one of `talon.config.schema.DENSE_KINDS` (`SynthConfig.dense_kind`,
`loss.dense_kind`):
- `normals`: the unit surface normal, in the camera frame (x right, y down, z forward: a face seen head-on has
  `n = (0, 0, -1)`); the direction a surface faces;
- `coords`: the offset of the surface point from the centre `c` of the craft's bounding box, over half that
  box's diagonal `s` (`Spacecraft.coord_frame`), in the camera frame: `v = R (p - c) / s`, `|v_i| <= 1`. In the
  body frame (`to_body_frame`) it is the point's normalised object coordinates `(p - c) / s`: which part of the
  craft a pixel shows, and with it the attitude.

Encoding `(H, W, 4) uint8`: channels 0-2 hold `128 + 127 * coverage * v`, channel 3 holds `255 * coverage`;
the background, and the fill of a crop that reaches past the frame, is `BACKGROUND = (128, 128, 128, 0)`. The
encoding is linear in `coverage * v`, so resampling it (the crop's area filter and bilinear warp, the jitter,
average pooling) gives the coverage-weighted mean vector of the new pixel (for normals, whose direction is the
mean surface direction), and its alpha is the spacecraft's share of the pixel. Both kinds are camera-frame
vectors, so a picture turned about the optical axis turns them alike (`turn_dense`).

The generator writes it beside each frame as `<frame>.dense.png` (`talon synth --dense`); shards carry it
cropped like the image. `to_body_frame` re-expresses the vectors in the spacecraft's own frame
(`loss.dense_frame: body`): normals then name the surface a patch shows rather than the way it faces the
camera, and coords become object coordinates.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
from scipy.spatial.transform import Rotation

from talon.data.formats.base import DatasetError
from talon.geometry.rotations import quat_to_matrix

CHANNELS = 4
SUFFIX = ".dense.png"
MID, HALF_RANGE, FULL = 128.0, 127.0, 255.0  # vector channel = MID + HALF_RANGE * coverage * v; alpha = FULL * c
BACKGROUND = (MID, MID, MID, 0.0)  # what no spacecraft encodes to: the crop's fill outside the frame


def dense_suffix(dense: bool, kind: str) -> str:
    """What a folder of data with (or without) dense labels of `kind` adds to its name: `-dense`, `-dense-coords`
    or nothing (normals keep the name they had before there was another kind)."""
    return f"-dense{'-coords' * (kind == 'coords')}" if dense else ""


def dense_path(image: Path) -> Path:
    """Where the dense labels of the frame image `image` are: `<stem>.dense.png` beside it."""
    return image.with_name(image.stem + SUFFIX)


def encode_dense(vectors: np.ndarray, coverage: np.ndarray) -> np.ndarray:
    """Camera-frame vectors `(H, W, 3)` (components in [-1, 1]) and coverage `(H, W)` in [0, 1] ->
    `(H, W, 4) uint8`."""
    scaled = np.clip(vectors, -1.0, 1.0) * coverage[..., None]
    out = np.empty((*coverage.shape, CHANNELS), np.uint8)
    out[..., :3] = np.rint(MID + HALF_RANGE * scaled)
    out[..., 3] = np.rint(FULL * np.clip(coverage, 0.0, 1.0))
    return out


def decode_dense(encoded: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """`(..., 4)` encoded values (uint8 or resampled floats) -> `coverage * v (..., 3)` and coverage `(...)`,
    both float32."""
    x = np.asarray(encoded, np.float32)
    return (x[..., :3] - MID) / HALF_RANGE, x[..., 3] / FULL


def turn_dense(encoded: np.ndarray, angle: float) -> np.ndarray:
    """The vectors of encoded labels `(..., 4) uint8` turned with a picture turned by `angle`
    (`talon.geometry.crop.turn_matrix`: the camera turned about its optical axis, which turns each camera-frame
    vector's (x, y) by the same `R`; z and coverage are unchanged). The encoding is linear in `coverage * v`, so this is
    exact up to the rounding back to uint8."""
    out = np.asarray(encoded, np.float32).copy()
    cos, sin = np.float32(np.cos(angle)), np.float32(np.sin(angle))
    x, y = out[..., 0] - MID, out[..., 1] - MID
    out[..., 0], out[..., 1] = MID + cos * x - sin * y, MID + sin * x + cos * y
    return np.clip(np.rint(out), 0, FULL).astype(np.uint8)


def to_body_frame(encoded: np.ndarray, q: np.ndarray, angle: np.ndarray) -> np.ndarray:
    """Encoded labels `(..., S, S, 4) uint8` of frames with poses `q (..., 4)` (xyzw, body -> camera: a camera
    vector is `v_c = R v_b`) whose pictures were turned by `angle (...)` (`turn_dense`: `v' = T v_c`) -> the
    same labels with body-frame vectors `v_b = R^T T^T v'`; coverage unchanged. Linear in `coverage * v`, so
    exact up to the rounding back to uint8."""
    # T (..., 3, 3): the picture's turn is the camera's about its optical axis
    turn = Rotation.from_euler("z", np.reshape(angle, (-1, 1))).as_matrix().reshape(*np.shape(angle), 3, 3)
    body_from_turned = np.swapaxes(turn @ quat_to_matrix(q), -1, -2)  # (T R)^T = R^T T^T
    out = np.asarray(encoded, np.float32).copy()
    vectors = (out[..., :3] - MID).reshape(*out.shape[:-3], -1, 3)  # (..., S * S, 3)
    # A batched matmul, not `einsum`, which loops in numpy's own code: the product is 20x faster for a batch of
    # 64 x 2 crops of 128 px ("Measurements behind defaults" in docs/results.md).
    rotated = vectors @ np.swapaxes(body_from_turned.astype(np.float32), -1, -2)  # v_b^T = v'^T (R^T T^T)^T
    out[..., :3] = MID + rotated.reshape(*out.shape[:-1], 3)
    return np.clip(np.rint(out), 0, FULL).astype(np.uint8)


def write_dense(path: Path, encoded: np.ndarray) -> None:
    """Write encoded dense labels as a lossless 4-channel PNG (the order of the channels is kept as is)."""
    ok, png = cv2.imencode(".png", encoded)
    if not ok:
        raise RuntimeError(f"{path}: PNG encoding of the dense labels failed")
    path.write_bytes(png.tobytes())


def require_dense(path: Path) -> Path:
    """`path`, if the dense-label file is there; else a `DatasetError` naming it."""
    if not path.is_file():
        raise DatasetError(f"{path}: dense labels not found (generate the data with `talon synth --dense`)")
    return path


def read_dense(path: Path, width: int, height: int) -> np.ndarray:
    """The dense labels at `path` as `(height, width, 4) uint8`; missing, unreadable or of another size: a
    `DatasetError` naming the file."""
    encoded = cv2.imread(str(require_dense(path)), cv2.IMREAD_UNCHANGED)
    if encoded is None or encoded.ndim != 3 or encoded.shape[2] != CHANNELS:
        raise DatasetError(f"{path}: not a 4-channel PNG of dense labels")
    if encoded.shape[:2] != (height, width):
        raise DatasetError(f"{path}: dense labels are {encoded.shape[1]}x{encoded.shape[0]}, the image "
                           f"{width}x{height}")
    return encoded
