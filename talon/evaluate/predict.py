"""Predictions over one sequence: clip windows covering every frame once, a crop per frame, keypoints, PnP.

Crop modes (`--crop`), each a square crop with the training margin unless the model was trained on full frames
(`data.crop: full`; then every mode shows it the letterboxed full frames, as in training):

- `gt`: around the ground-truth box of the labels (the paper's per-frame protocol, comparable with prior work);
- `full`: no labels used; a first pass on the letterboxed full frames finds the target (its keypoints' box,
  `bbox_from_points`) and a second pass runs on the crop around it, window by window (the Serve behaviour);
- `tracking`: no labels used; the first window is found as in `full`, every later one is cut around the boxes
  of the previous window's recovered poses (the keypoint model reprojected; failed frames left out),
  extrapolated at constant velocity to each of its frames: one model pass per window instead of two. A
  window that loses the target (fewer than half its poses recovered) is found again as in `full` at once.

Windows are `clip_windows(n, T)`: consecutive, the last shifted back to end on the last frame; each frame's pose
comes from the window that owns it. Keypoints come from a `KeypointSource` (the model through `ModelKeypoints`;
tests pass one derived from ground truth), so the cropping, PnP and bookkeeping are one piece of code.
"""

from __future__ import annotations

import dataclasses
import warnings
from collections.abc import Callable, Iterable

import numpy as np

from talon.cli.errors import InputError
from talon.config.schema import DataConfig
from talon.data.clips import clip_windows
from talon.data.formats.base import Sequence, UnreadableImage, read_image_rgb
from talon.evaluate import CROP_MODES
from talon.geometry.camera import Camera
from talon.geometry.crop import (
    CropTransform,
    crop_from_bbox,
    crops_around,
    extrapolate_boxes,
    full_frame_crop,
    reprojected_box,
)
from talon.inference import ModelOutput, PoseEstimator
from talon.inference.online import OnlineSession
from talon.model.pose import FramePose, recover_poses, to_original_pixels

REDETECT_BELOW = 0.5  # tracking re-detects when fewer than this share of the previous window's poses succeeded

KeypointSource = Callable[[list[int], list[CropTransform]], ModelOutput]
"""`(frame indices (T,), crops (T,)) -> ModelOutput` with `coords (T, K, 2)` normalised in each frame's crop."""


@dataclasses.dataclass(frozen=True)
class CropSpec:
    """What every crop needs: the model input `size`, the training `margin`, and whether it takes full frames."""

    size: int
    margin: float
    full_frames: bool

    @classmethod
    def of(cls, data: DataConfig) -> CropSpec:
        """The crops a model trained with these data settings expects."""
        return cls(size=data.image_size, margin=data.crop_margin, full_frames=data.crop == "full")


@dataclasses.dataclass
class SequencePrediction:
    """Per frame of one sequence (`n` frames): `q (n, 4)` xyzw, `t (n, 3)` m, `ok (n,)`, `keypoints_px (n, K, 2)`
    original pixels, `confidence (n, K)`, `reprojection_px (n,)`, `crops (n, 3)` as `CropTransform.to_array`,
    `readable (n,)` false for a frame whose image could not be decoded (it is also a failed frame)."""

    sequence: str
    q: np.ndarray
    t: np.ndarray
    ok: np.ndarray
    keypoints_px: np.ndarray
    confidence: np.ndarray
    reprojection_px: np.ndarray
    crops: np.ndarray
    readable: np.ndarray


# The per-frame arrays of a prediction: the one list that Ray actors, the frame table and `predictions.npz` use.
PER_FRAME = tuple(f.name for f in dataclasses.fields(SequencePrediction) if f.name != "sequence")


class FrameReader:
    """The frames of `sequence` as RGB images, by index. A frame that cannot be decoded (truncated, corrupt) is
    recorded in `unreadable` with the reason, warned about once, and read as a black image, so the sequence
    goes on; `predict_with` then counts it as an unreadable, failed frame rather than scoring a pose from it."""

    def __init__(self, sequence: Sequence) -> None:
        self.sequence = sequence
        self.unreadable: dict[int, str] = {}

    def __call__(self, f: int) -> np.ndarray:
        camera = self.sequence.camera
        try:
            return read_image_rgb(self.sequence.frames[f].image, camera)
        except UnreadableImage as err:  # one bad frame; a wrong image size stays an error of the dataset
            if f not in self.unreadable:
                warnings.warn(f"unreadable frame, counted as a failure: {err}", stacklevel=2)
            self.unreadable[f] = str(err)
            return np.zeros((camera.height, camera.width, 3), np.uint8)


class ModelKeypoints:
    """The model's keypoints for frames of one sequence, reading each window's images through `reader` (only
    the frames of the window at hand are kept: the last, shifted window reuses those it shares with the one
    before)."""

    def __init__(self, estimator: PoseEstimator, reader: FrameReader) -> None:
        self.estimator, self.reader = estimator, reader
        self._cache: dict[int, np.ndarray] = {}

    def __call__(self, frames: list[int], crops: list[CropTransform]) -> ModelOutput:
        self._cache = {f: self._cache[f] if f in self._cache else self.reader(f) for f in frames}
        return self.estimator.predict_keypoints([self._cache[f] for f in frames], crops)


def mark_unreadable(prediction: SequencePrediction, unreadable: Iterable[int]) -> SequencePrediction:
    """`prediction` with the frames `unreadable` failed (no pose) and flagged as unreadable."""
    frames = list(unreadable)
    prediction.readable[frames] = False
    prediction.ok[frames] = False
    prediction.q[frames], prediction.t[frames], prediction.reprojection_px[frames] = np.nan, np.nan, np.nan
    return prediction


def _run(source: KeypointSource, frames: list[int], crops: list[CropTransform], camera: Camera,
         keypoints_3d: np.ndarray) -> list[FramePose]:
    result = source(frames, crops)
    return recover_poses(result.coords, crops, camera, keypoints_3d, result.confidence)


def _detect(source: KeypointSource, frames: list[int], camera: Camera, spec: CropSpec) -> list[CropTransform]:
    """Crops from a first pass on the letterboxed full frames (the box of its keypoints)."""
    full = [full_frame_crop(camera.width, camera.height, spec.size)] * len(frames)
    uv = to_original_pixels(source(frames, full).coords, full)  # (T, K, 2) original pixels
    return crops_around(uv, camera.width, camera.height, spec.size, spec.margin)


def _track(frames: list[int], poses: list[FramePose], camera: Camera, keypoints_3d: np.ndarray
           ) -> tuple[list[int], np.ndarray] | None:
    """The frames whose pose was recovered and the box of the keypoint model reprojected with it `(m, 4)`, or
    None (re-detect) when fewer than `REDETECT_BELOW` of the window's poses were recovered."""
    ok = [i for i, pose in enumerate(poses) if pose.ok]
    if len(ok) < REDETECT_BELOW * len(poses):
        return None
    boxes = np.stack([reprojected_box(keypoints_3d, poses[i].q, poses[i].t, camera) for i in ok])
    return [frames[i] for i in ok], boxes


def predict_sequence(sequence: Sequence, source: KeypointSource, spec: CropSpec, clip_len: int,
                     keypoints_3d: np.ndarray, mode: str) -> SequencePrediction:
    """Poses of every frame of `sequence` with crops chosen by `mode` (one of `CROP_MODES`). A frame whose
    PnP failed gets NaN `q`, `t` and `reprojection_px` (its metrics are the worst pose's)."""
    if mode not in CROP_MODES:
        raise InputError(f"crop mode {mode!r}: expected one of {', '.join(CROP_MODES)}")
    camera = sequence.camera
    out = _no_poses(sequence, len(keypoints_3d))
    track: tuple[list[int], np.ndarray] | None = None
    for frames, counted in clip_windows(len(sequence.frames), clip_len):
        if spec.full_frames:
            crops = [full_frame_crop(camera.width, camera.height, spec.size)] * len(frames)
        elif mode == "gt":
            crops = [crop_from_bbox(sequence.frames[f].bbox, spec.size, spec.margin) for f in frames]
        elif mode == "tracking" and track is not None:
            crops = [crop_from_bbox(b, spec.size, spec.margin) for b in extrapolate_boxes(*track, frames)]
        else:
            crops = _detect(source, frames, camera, spec)
        poses = _run(source, frames, crops, camera, keypoints_3d)
        if mode == "tracking" and not spec.full_frames:
            found = _track(frames, poses, camera, keypoints_3d)
            if found is None and track is not None:  # lost: find the target again in this window
                crops = _detect(source, frames, camera, spec)
                poses = _run(source, frames, crops, camera, keypoints_3d)
                found = _track(frames, poses, camera, keypoints_3d)
            track = found
        for f, owns, pose, crop in zip(frames, counted, poses, crops, strict=True):
            if owns:
                _record(out, f, pose, crop)
    return out


def predict_sequence_online(sequence: Sequence, estimator: PoseEstimator, reader: FrameReader, mode: str
                            ) -> SequencePrediction:
    """Each frame's pose from the causal window ending at it, as the stream computes it (`talon.inference.online`):
    frames pushed in order. Crop `mode`: `gt` gives every frame its true box; `tracking` none (the first frame
    is detected, the rest tracked, a lost frame detected again); `full` none and no track (every frame
    detected)."""
    if mode not in CROP_MODES:
        raise InputError(f"crop mode {mode!r}: expected one of {', '.join(CROP_MODES)}")
    session = OnlineSession(estimator, sequence.camera, track=mode == "tracking")
    out = _no_poses(sequence, len(estimator.keypoints.points))
    for f, frame in enumerate(sequence.frames):
        answered = session.push(reader(f), frame.bbox if mode == "gt" else None)
        _record(out, f, answered.pose, answered.crop)
    return out


def _no_poses(sequence: Sequence, k: int) -> SequencePrediction:
    """A prediction of `sequence` with every frame failed, to be filled by `_record`."""
    n = len(sequence.frames)
    return SequencePrediction(sequence=sequence.id, q=np.full((n, 4), np.nan), t=np.full((n, 3), np.nan),
                              ok=np.zeros(n, bool), keypoints_px=np.zeros((n, k, 2)), confidence=np.zeros((n, k)),
                              reprojection_px=np.full(n, np.nan), crops=np.zeros((n, 3)), readable=np.ones(n, bool))


def _record(out: SequencePrediction, f: int, pose: FramePose, crop: CropTransform) -> None:
    """Frame `f`'s keypoints, crop and (if PnP succeeded) pose into `out`."""
    out.ok[f], out.keypoints_px[f], out.confidence[f] = pose.ok, pose.keypoints_px, pose.confidence
    out.crops[f] = crop.to_array()
    if pose.ok:
        out.q[f], out.t[f], out.reprojection_px[f] = pose.q, pose.t, pose.reprojection_error_px
