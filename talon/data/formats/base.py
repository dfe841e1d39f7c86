"""The one in-memory description every dataset reader produces.

A `Dataset` is a split of ordered `Sequence`s of `Frame`s with pose (body -> camera, xyzw, metres), the
camera, and 2D keypoints / visibility / bbox derived from the 3D keypoint model and the label pose.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
from PIL import Image, UnidentifiedImageError

from talon.cli.errors import InputError
from talon.geometry.camera import Camera, in_image, project
from talon.geometry.crop import bbox_from_points
from talon.geometry.rotations import canonical_quat, is_unit, quat_to_matrix
from talon.storage.files import read_json as read_json_file

CARD = "dataset_card.json"  # written last by the generator: its presence marks a complete synthetic dataset


class DatasetError(InputError):
    """A dataset file that is missing or malformed; the message names the file (and row)."""


@dataclass(frozen=True)
class KeypointModel:
    """`points (K, 3)` in metres, body frame; `diameter` in metres (for ADD-0.1d)."""

    points: np.ndarray
    names: tuple[str, ...]
    diameter: float

    @classmethod
    def from_json(cls, path: Path) -> KeypointModel:
        """`keypoints.json`: `keypoints_3d` (K x 3, metres), `names`, `diameter`."""
        data = read_json(path)
        try:
            points = np.asarray(data["keypoints_3d"], dtype=np.float64)
            names = tuple(data.get("names") or (f"kp{i}" for i in range(len(points))))
            diameter = float(data["diameter"])
        except KeyError as err:
            raise DatasetError(f"{path}: missing key {err.args[0]!r}") from err
        except (TypeError, ValueError) as err:
            raise DatasetError(f"{path}: {err}") from err
        if points.ndim != 2 or points.shape[1] != 3 or len(points) < 4:
            raise DatasetError(f"{path}: keypoints_3d must be at least 4 rows of 3 numbers, got {points.shape}")
        if len(names) != len(points):
            raise DatasetError(f"{path}: {len(names)} names for {len(points)} keypoints")
        if not np.all(np.isfinite(points)) or not diameter > 0:
            raise DatasetError(f"{path}: keypoints must be finite and diameter positive")
        return cls(points=points, names=names, diameter=diameter)

    def to_json(self) -> dict:
        return {"keypoints_3d": self.points.tolist(), "names": list(self.names), "diameter": self.diameter}


@dataclass(frozen=True)
class Frame:
    """One labelled image. `keypoints_2d (K, 2)` original pixels, `visibility (K,)`, `bbox (x0, y0, x1, y1)`."""

    image: Path
    index: int
    q: np.ndarray
    t: np.ndarray
    keypoints_2d: np.ndarray
    visibility: np.ndarray
    bbox: np.ndarray


@dataclass(frozen=True)
class Sequence:
    id: str
    camera: Camera
    frames: tuple[Frame, ...]


@dataclass(frozen=True)
class Dataset:
    root: Path
    format: str
    split: str
    keypoints: KeypointModel
    sequences: tuple[Sequence, ...]

    @property
    def num_frames(self) -> int:
        return sum(len(s.frames) for s in self.sequences)


class UnreadableImage(DatasetError):
    """A frame's image file is missing, not an image, truncated or corrupt (one frame, not the dataset)."""


def read_image_rgb(path: Path, camera: Camera | None = None) -> np.ndarray:
    """An image file as RGB `uint8 (H, W, 3)`. Missing, not an image, truncated or corrupt (a decoder error,
    where OpenCV would print a libjpeg warning and return a half-grey frame), or (with `camera`) not the
    camera's size: a `DatasetError` naming the file. Decoded by Pillow, which refuses truncated files."""
    try:
        img = Image.open(path)
    except FileNotFoundError as err:
        raise UnreadableImage(f"{path}: image file not found") from err
    except UnidentifiedImageError as err:
        raise UnreadableImage(f"{path}: cannot decode image (not an image)") from err
    with img:
        if camera is not None and img.size != (camera.width, camera.height):
            raise DatasetError(f"{path}: image is {img.size[0]}x{img.size[1]}, camera says "
                               f"{camera.width}x{camera.height}")
        try:
            img.load()
        except (OSError, SyntaxError) as err:
            raise UnreadableImage(f"{path}: cannot decode image (truncated or corrupt: {err})") from err
        return np.asarray(img.convert("RGB"))


def read_json(path: Path) -> dict:
    return read_json_file(path, DatasetError)


def parse_floats(row: dict, columns: tuple[str, ...], where: str) -> np.ndarray:
    """The named columns of one CSV row as floats; names the file, row and column on failure."""
    values = []
    for col in columns:
        raw = row.get(col)
        if raw is None or raw == "":
            raise DatasetError(f"{where}: missing value for column {col!r}")
        try:
            values.append(float(raw))
        except ValueError as err:
            raise DatasetError(f"{where}: column {col!r}: cannot parse {raw!r} as a number") from err
    out = np.array(values)
    if not np.all(np.isfinite(out)):
        raise DatasetError(f"{where}: non-finite value in {columns}")
    return out


def checked_quat(q: np.ndarray, where: str) -> np.ndarray:
    """Canonicalise a label quaternion; a non-unit one is a label error, not something to renormalise away."""
    if not is_unit(q):
        raise DatasetError(f"{where}: quaternion {q.tolist()} is not unit (norm {np.linalg.norm(q):.6f})")
    return canonical_quat(q)


def parse_visibility(raw: str | None, k: int, where: str) -> np.ndarray:
    """Optional per-keypoint visibility string of '0'/'1' (self-occlusion from the source)."""
    if raw is None or raw == "":
        return np.ones(k, bool)
    if len(raw) != k or set(raw) - {"0", "1"}:
        raise DatasetError(f"{where}: visibility {raw!r} must be {k} characters of 0/1")
    return np.array([c == "1" for c in raw])


def make_frame(image: Path, index: int, q: np.ndarray, t: np.ndarray, camera: Camera, keypoints: KeypointModel,
               source_visibility: np.ndarray, where: str) -> Frame:
    """Derive the 2D labels: keypoints = projection of the model with the label pose; visible = in the image,
    in front of the camera, and not self-occluded where the source says so."""
    if not image.is_file():
        raise DatasetError(f"{where}: image {image} not found")
    if t[2] <= 0:
        raise DatasetError(f"{where}: translation {t.tolist()} puts the target behind the camera")
    uv, visible, bbox = frame_labels(keypoints.points, quat_to_matrix(q), t, camera, source_visibility)
    return Frame(image=image, index=index, q=q, t=t, keypoints_2d=uv, visibility=visible, bbox=bbox)


def frame_labels(points: np.ndarray, R: np.ndarray, t: np.ndarray, camera: Camera,
                 source_visibility: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The 2D labels of the keypoint model `points (K, 3)` seen with pose `R (3, 3)`, `t (3,)`: keypoints
    `(K, 2)` in pixels, visibility `(K,)` (in the image, in front of the camera, and `source_visibility`) and the
    box `(x0, y0, x1, y1)`."""
    uv = project(points, R, t, camera)
    depth = (points @ R.T + t)[:, 2]
    visible = in_image(uv, camera) & (depth > 0) & source_visibility
    # The box spans every landmark (occluded ones still bound the spacecraft), clipped to the image.
    bbox = bbox_from_points(uv, camera.width, camera.height)
    return uv, visible, bbox
