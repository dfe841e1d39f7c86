"""Predictions over one sequence: clip windows covering every frame once, a crop per frame, keypoints, PnP.

Crop modes (`--crop`), each a square crop with the training margin unless the model was trained on full frames
(`data.crop: full`; then every mode shows it the letterboxed full frames, as in training):

- `gt`: around the ground-truth box of the labels (the paper's per-frame protocol, comparable with prior work);
- `full`: no labels used; a first pass on the letterboxed full frames finds the target (its keypoints' box,
  `bbox_from_points`) and a second pass runs on the crop around it, window by window (the Serve behaviour);
- `tracking`: no labels used; the first window (and any window after one whose poses mostly failed) is found
  as in `full`, every later window is cut around the box predicted for the previous window, extrapolated at
  constant velocity to each of its frames (one model pass per window instead of two).

Windows are `clip_windows(n, T)`: consecutive, the last shifted back to end on the last frame; each frame's pose
comes from the window that owns it. Keypoints come from a `KeypointSource` (the model through `ModelKeypoints`;
tests pass one derived from ground truth), so the cropping, PnP and bookkeeping are one piece of code.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import cv2
import numpy as np

from talon.config import DataConfig
from talon.data.clips import clip_windows
from talon.data.formats.base import DatasetError, Sequence
from talon.geometry.camera import Camera
from talon.geometry.crop import CropTransform, bbox_from_points, crop_from_bbox, full_frame_crop
from talon.inference import ModelOutput, PoseEstimator
from talon.model.pose import recover_poses, to_original_pixels

CROP_MODES = ("gt", "full", "tracking")
REDETECT_BELOW = 0.5  # tracking re-detects when fewer than this share of the previous window's poses succeeded

KeypointSource = Callable[[list[int], list[CropTransform]], ModelOutput]
"""`(frame indices (T,), crops (T,)) -> ModelOutput` with `coords (T, K, 2)` normalised in each frame's crop."""


@dataclass(frozen=True)
class CropSpec:
    """What every crop needs: the model input `size`, the training `margin`, and whether it takes full frames."""

    size: int
    margin: float
    full_frames: bool

    @classmethod
    def of(cls, data: DataConfig) -> CropSpec:
        return cls(size=data.image_size, margin=data.crop_margin, full_frames=data.crop == "full")


@dataclass
class SequencePrediction:
    """Per frame of one sequence (`n` frames): `q (n, 4)` xyzw, `t (n, 3)` m, `ok (n,)`, `keypoints_px (n, K, 2)`
    original pixels, `confidence (n, K)`, `reprojection_px (n,)`, `crops (n, 3)` as `CropTransform.to_array`."""

    sequence: str
    q: np.ndarray
    t: np.ndarray
    ok: np.ndarray
    keypoints_px: np.ndarray
    confidence: np.ndarray
    reprojection_px: np.ndarray
    crops: np.ndarray


def read_rgb(path: object) -> np.ndarray:
    """An image file as RGB `uint8 (H, W, 3)`; a missing or unreadable file is a `DatasetError` naming it."""
    image = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if image is None:
        raise DatasetError(f"{path}: cannot read the image (missing or not an image)")
    return cv2.cvtColor(image, cv2.COLOR_BGR2RGB)


class ModelKeypoints:
    """The model's keypoints for frames of `sequence`, reading each window's images from disk (the last window
    reuses the frames it shares with the one before, so memory stays at about two windows)."""

    def __init__(self, estimator: PoseEstimator, sequence: Sequence) -> None:
        self.estimator, self.sequence = estimator, sequence
        self._cache: dict[int, np.ndarray] = {}

    def __call__(self, frames: list[int], crops: list[CropTransform]) -> ModelOutput:
        self._cache = {f: self._cache.get(f) if f in self._cache else read_rgb(self.sequence.frames[f].image)
                       for f in frames}
        images = [self._cache[f] for f in frames]
        camera = self.sequence.camera
        for f, image in zip(frames, images, strict=True):
            if image.shape[:2] != (camera.height, camera.width):
                raise DatasetError(f"{self.sequence.frames[f].image}: image is {image.shape[1]}x{image.shape[0]}, "
                                   f"the camera is {camera.width}x{camera.height}")
        return self.estimator.predict_keypoints(images, crops)


def _box(coords: np.ndarray, crops: list[CropTransform], camera: Camera) -> np.ndarray:
    """Boxes `(n, 4)` `(x0, y0, x1, y1)` of keypoints `coords (n, K, 2)` normalised in `crops`."""
    return np.stack([bbox_from_points(p, camera.width, camera.height) for p in to_original_pixels(coords, crops)])


def _detect(source: KeypointSource, frames: list[int], camera: Camera, spec: CropSpec) -> list[CropTransform]:
    """Crops from a first pass on the letterboxed full frames."""
    full = [full_frame_crop(camera.width, camera.height, spec.size)] * len(frames)
    return [crop_from_bbox(b, spec.size, spec.margin) for b in _box(source(frames, full).coords, full, camera)]


def _extrapolate(frames: list[int], boxes: np.ndarray, targets: list[int]) -> np.ndarray:
    """Boxes at frames `targets`: centre and log-size of `boxes (n, 4)` at `frames` fitted linearly in time."""
    f = np.asarray(frames, np.float64)
    centre = (boxes[:, :2] + boxes[:, 2:]) / 2.0  # (n, 2)
    log_size = np.log(np.maximum(boxes[:, 2:] - boxes[:, :2], 1.0))  # (n, 2)
    values = np.concatenate([centre, log_size], axis=1)  # (n, 4)
    if len(set(frames)) > 1:
        slope, intercept = np.polyfit(f, values, 1)  # (4,), (4,)
    else:
        slope, intercept = np.zeros(4), values[0]
    at = np.asarray(targets, np.float64)[:, None] * slope + intercept  # (m, 4)
    half = np.exp(at[:, 2:]) / 2.0
    return np.concatenate([at[:, :2] - half, at[:, :2] + half], axis=1)


def predict_sequence(sequence: Sequence, source: KeypointSource, spec: CropSpec, clip_len: int,
                     keypoints_3d: np.ndarray, mode: str) -> SequencePrediction:
    """Poses of every frame of `sequence` with crops chosen by `mode` (one of `CROP_MODES`)."""
    if mode not in CROP_MODES:
        raise ValueError(f"crop mode {mode!r}: expected one of {', '.join(CROP_MODES)}")
    camera, n, k = sequence.camera, len(sequence.frames), len(keypoints_3d)
    out = SequencePrediction(sequence=sequence.id, q=np.zeros((n, 4)), t=np.zeros((n, 3)), ok=np.zeros(n, bool),
                             keypoints_px=np.zeros((n, k, 2)), confidence=np.zeros((n, k)),
                             reprojection_px=np.full(n, np.nan), crops=np.zeros((n, 3)))
    previous: tuple[list[int], np.ndarray, float] | None = None  # frames, predicted boxes, share of ok poses
    for frames, counted in clip_windows(n, clip_len):
        if spec.full_frames:
            crops = [full_frame_crop(camera.width, camera.height, spec.size)] * len(frames)
        elif mode == "gt":
            crops = [crop_from_bbox(sequence.frames[f].bbox, spec.size, spec.margin) for f in frames]
        elif mode == "tracking" and previous is not None and previous[2] >= REDETECT_BELOW:
            boxes = _extrapolate(previous[0], previous[1], frames)
            crops = [crop_from_bbox(b, spec.size, spec.margin) for b in boxes]
        else:
            crops = _detect(source, frames, camera, spec)
        result = source(frames, crops)
        poses = recover_poses(result.coords, crops, camera, keypoints_3d, result.confidence)
        previous = (frames, _box(result.coords, crops, camera), float(np.mean([p.ok for p in poses])))
        for f, owns, pose, crop in zip(frames, counted, poses, crops, strict=True):
            if owns:
                out.q[f], out.t[f], out.ok[f] = pose.q, pose.t, pose.ok
                out.keypoints_px[f], out.confidence[f] = pose.keypoints_px, pose.confidence
                out.reprojection_px[f], out.crops[f] = pose.reprojection_error_px, crop.to_array()
    return out
