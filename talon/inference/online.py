"""Online pose: one frame in, its pose out, from the causal window of the last `T` frames (the stream
`WS /v1/stream` and `talon evaluate --mode online`).

Windows: frame `i`'s window is frames `max(0, i - T + 1) .. i`; before `T` frames exist it is padded at the
front by repeating the first frame. The pose is the window's last position. Each frame is cropped once, when it
arrives, and keeps that crop in every window it enters.

Crops, in order of preference: a box given with the frame (the opening box of a stream, evaluation's `gt`
boxes); the track (the keypoint model reprojected with the last recovered poses, extrapolated at constant
velocity from the last two); detection (a first pass on the letterboxed full frame, the offline `full` crop).
A tracked frame whose pose fails (PnP) or whose mean keypoint confidence falls below `min_confidence` is
detected again at once; a model trained on full frames always sees the letterboxed full frame.

Token cache: with a backend that splits (`SplitNetwork`: torch), the blocks before the first adapted one run
once per frame and their tokens are kept for the `T - 1` windows that follow, so a frame costs one frame's
prefix plus one window's suffix. Without it (`cache=False`) the crops are kept and the prefix runs on the whole
window each time. Either way a splitting backend decodes only the window's last position (the decoder's
up-stages are per frame). An ONNX export is one graph: the whole network runs on every window and the last
position is taken from its outputs. All run `PoseEstimator`'s network and crops; they agree to float rounding
(the tests hold them to 1e-4 normalised in fp32; bf16 tokens are rounded once more).
"""

from __future__ import annotations

import time
from collections import deque
from dataclasses import dataclass, field
from typing import cast

import numpy as np
import torch

from talon.geometry.camera import Camera
from talon.geometry.crop import CropTransform, crop_from_bbox, extrapolate_boxes, full_frame_crop, reprojected_box
from talon.inference import ModelOutput, PoseEstimator, SplitNetwork, Tokens, add_time
from talon.model.pose import FramePose, recover_poses

MIN_CONFIDENCE = 0.05  # mean keypoint confidence (heatmap mass near the keypoint) below which a track is lost
CROP_SOURCES = ("box", "track", "detect", "full")


@dataclass(frozen=True)
class OnlineFrame:
    """One answered frame: its `index` in the stream, its pose, the crop it was seen through and how that crop
    was chosen (one of `CROP_SOURCES`), and seconds per stage (`crop`, `prefix`: the new frame's, with the cache;
    `model`: the rest of the network, the whole window's without it; `pnp`)."""

    index: int
    pose: FramePose
    crop: CropTransform
    crop_source: str
    timings: dict[str, float] = field(default_factory=dict)


@dataclass(frozen=True)
class _Seen:
    """A frame as its windows need it: the crop, and its prefix tokens `(1, 1, L, D)` (cache) or its warped
    crop `(S, S, 3)` uint8 (no cache)."""

    crop: CropTransform
    tokens: torch.Tensor | None
    pixels: np.ndarray | None


class OnlineSession:
    """One stream of frames from one camera; `push` answers each frame as it arrives. Holds at most `T` frames."""

    def __init__(self, estimator: PoseEstimator, camera: Camera, cache: bool = True, track: bool = True,
                 min_confidence: float = MIN_CONFIDENCE) -> None:
        self.estimator, self.camera = estimator, camera
        network = estimator.network
        self.split = cast(SplitNetwork, network) if network.splits else None
        self.cache = cache and self.split is not None
        self.track_enabled, self.min_confidence = track, min_confidence
        self.full_frames = estimator.cfg.data.crop == "full"
        self.window: deque[_Seen] = deque(maxlen=estimator.clip_len)
        self.track: deque[tuple[int, np.ndarray]] = deque(maxlen=2)  # (frame index, box) of the last tracked frames
        self.index = 0

    def push(self, image: np.ndarray, box: np.ndarray | None = None) -> OnlineFrame:
        """The pose of the next frame, RGB `(H, W, 3)` of the camera's size; `box (4,)` `(x0, y0, x1, y1)`
        pixels around the spacecraft, if known."""
        timings: dict[str, float] = {}
        start = time.perf_counter()
        crop, source = self._choose_crop(image, box)
        timings["crop"] = time.perf_counter() - start
        pose = self._infer(image, crop, timings)
        if source == "track" and not self._holds(pose):  # lost: find the target in this frame again
            self.window.pop()
            start = time.perf_counter()
            crop, source = self._detect(image), "detect"
            timings["crop"] += time.perf_counter() - start
            pose = self._infer(image, crop, timings)
        if self._holds(pose):
            self.track.append((self.index, reprojected_box(self.estimator.keypoints.points, pose.q, pose.t,
                                                           self.camera)))
        else:
            self.track.clear()
        frame = OnlineFrame(index=self.index, pose=pose, crop=crop, crop_source=source, timings=timings)
        self.index += 1
        return frame

    def _holds(self, pose: FramePose) -> bool:
        return bool(pose.ok) and float(np.mean(pose.confidence)) >= self.min_confidence

    def _choose_crop(self, image: np.ndarray, box: np.ndarray | None) -> tuple[CropTransform, str]:
        size, margin = self.estimator.size, self.estimator.margin
        if self.full_frames:
            return full_frame_crop(self.camera.width, self.camera.height, size), "full"
        if box is not None:
            return crop_from_bbox(np.asarray(box, np.float64), size, margin), "box"
        if self.track_enabled and self.track:
            frames, boxes = zip(*self.track, strict=True)
            predicted = extrapolate_boxes(list(frames), np.stack(boxes), [self.index])[0]
            return crop_from_bbox(predicted, size, margin), "track"
        return self._detect(image), "detect"

    def _detect(self, image: np.ndarray) -> CropTransform:
        """The crop around the keypoints of a first pass on the letterboxed full frame (a static window)."""
        full = [full_frame_crop(self.camera.width, self.camera.height, self.estimator.size)]
        first = self.estimator.predict_keypoints([image], full)
        return self.estimator.crops_from_keypoints(first.coords, full, self.camera)[0]

    def _infer(self, image: np.ndarray, crop: CropTransform, timings: dict[str, float]) -> FramePose:
        """Add the frame seen through `crop` to the window and return the pose of the window's last position."""
        start = time.perf_counter()
        pixels = crop.warp(image)  # (S, S, 3)
        split = self.split
        if split is not None and self.cache:
            frame_tokens = split.prefix(self.estimator.model_input(pixels[None, None]))  # (1, 1, L, D)
            self.window.append(_Seen(crop=crop, tokens=frame_tokens, pixels=None))
            start = add_time(timings, "prefix", start)
        else:
            self.window.append(_Seen(crop=crop, tokens=None, pixels=pixels))
        seen = [self.window[0]] * (self.window.maxlen - len(self.window)) + list(self.window)  # T frames, oldest first
        if split is None:
            out = self.estimator.predict(np.stack([s.pixels for s in seen])[None])  # (1, T, S, S, 3) in
        else:
            if self.cache:  # T frames' (1, 1, L, D), joined by the network (`talon.inference.join_tokens`)
                tokens: Tokens = [cast(torch.Tensor, s.tokens) for s in seen]
            else:
                tokens = split.prefix(self.estimator.model_input(np.stack([s.pixels for s in seen])[None]))
            out = split.suffix(tokens)  # (1, 1, K, 2): the window's last position only
        start = add_time(timings, "model", start)
        last = ModelOutput(coords=out.coords[0, -1:], confidence=out.confidence[0, -1:])  # (1, K, 2), (1, K)
        pose = recover_poses(last.coords, [crop], self.camera, self.estimator.keypoints.points, last.confidence)[0]
        add_time(timings, "pnp", start)
        return pose

