"""In-process pose inference for posted frames: crops, clip windows, the model, PnP (Serve and evaluation use it).

Frames are RGB `uint8 (H, W, 3)` images of one camera. Without boxes the crop comes from two passes: the model
first sees the letterboxed full frames (`full_frame_crop`), its keypoints give a box (`bbox_from_points`, the
training box definition) and the second pass runs on the square crop around that box with the training margin.
Clip length: `n` frames are cut into windows of the model's `T` that cover every frame exactly once
(`clip_windows`): fewer than `T` frames are padded by repeating the last one, more than `T` give several
windows, the last shifted back to end on the last frame. Each frame's pose comes from the window that owns it.
A model trained on full frames (`data.crop: full`) gets the letterboxed full frames in one pass, boxes or not.

The network is a backend behind one call (`talon.inference.network.Network`): `TorchNetwork` (the checkpoint's
model in the config's `optim.precision` resolved for this host: `auto` is bf16 autocast only where bf16 is native)
or `OnnxNetwork` (an exported file in onnxruntime). Everything else
here (crops, windows, PnP in float64) is the same code for every backend. The model runs wherever the caller
says: `estimate` awaits a `predict` coroutine for every model call (Serve passes its cross-request batcher), and
`estimate_sync` calls `predict` directly.
"""

from __future__ import annotations

import asyncio
import time
from collections.abc import Awaitable, Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from talon.cli.errors import InputError
from talon.config.schema import TalonConfig
from talon.data.clips import clip_windows
from talon.data.formats.base import KeypointModel
from talon.geometry.camera import Camera
from talon.geometry.crop import CropTransform, crop_from_bbox, crops_around, full_frame_crop
from talon.inference.network import ModelOutput, Network
from talon.inference.onnx_backend import load_export
from talon.inference.torch_backend import TorchNetwork
from talon.model.checkpoint import load_model
from talon.model.pose import FramePose, recover_poses, to_original_pixels

CHECK_SIZE = 32  # side of the tiny input `self_check` runs in torch (2 x 2 patches); an export's side is fixed


@dataclass
class PoseEstimate:
    """One pose per posted frame, the crop each frame's final pass used, and seconds per stage."""

    poses: list[FramePose]
    crops: list[CropTransform]
    timings: dict[str, float] = field(default_factory=dict)


Predict = Callable[[np.ndarray], Awaitable[ModelOutput]]


def add_time(timings: dict[str, float], key: str, since: float) -> float:
    now = time.perf_counter()
    timings[key] = timings.get(key, 0.0) + now - since
    return now


class PoseEstimator:
    """A trained network (any backend) with its config and keypoint model; turns frames + camera (+ boxes) into
    poses."""

    def __init__(self, network: Network, cfg: TalonConfig, keypoints: KeypointModel) -> None:
        self.network = network
        self.backend = network.backend
        self.precision = network.precision
        self.cfg = cfg
        self.keypoints = keypoints
        self.size = cfg.data.image_size
        self.clip_len = cfg.data.clip_len
        self.margin = cfg.data.crop_margin

    @classmethod
    def from_checkpoint(cls, folder: Path, overrides: dict[str, Any] | None = None,
                        device: torch.device | str = "cpu") -> PoseEstimator:
        """Load a checkpoint folder (`talon.model.checkpoint` format) onto `device`; `overrides` as for
        `load_model`."""
        model, cfg, keypoints = load_model(Path(folder), overrides)
        return cls(TorchNetwork(model, cfg.optim.precision, device), cfg, keypoints)

    @classmethod
    def load(cls, folder: Path, backend: str = "torch", overrides: dict[str, Any] | None = None,
             threads: int | None = None, device: torch.device | str = "cpu") -> PoseEstimator:
        """A checkpoint folder (`backend='torch'`, on `device`) or an export folder (`onnx`, `onnx-int8`;
        `talon export`, on the CPU), whose network runs on `threads` threads (torch's setting for torch)."""
        if backend == "torch":
            return cls.from_checkpoint(folder, overrides, device)
        if overrides:
            raise InputError(f"{folder}: an export holds its whole network; {sorted(overrides)} cannot change it")
        network, cfg, keypoints = load_export(Path(folder), int8=backend == "onnx-int8", threads=threads)
        return cls(network, cfg, keypoints)

    @staticmethod
    def model_input(clips: np.ndarray) -> np.ndarray:
        """`clips (N, T, S, S, 3)` uint8 RGB crops -> the network's float32 `(N, T, 3, S, S)` in [0, 1]."""
        return np.ascontiguousarray(clips.transpose(0, 1, 4, 2, 3), dtype=np.float32) / np.float32(255.0)

    def predict(self, clips: np.ndarray) -> ModelOutput:
        """Model pass over `clips (N, T, S, S, 3)` uint8 RGB crops -> normalised keypoints and confidences."""
        return self.network(self.model_input(clips))

    async def _predict_here(self, clips: np.ndarray) -> ModelOutput:
        return self.predict(clips)

    def self_check(self) -> None:
        """Run the model on a tiny clip; raise `RuntimeError` if it fails or gives non-finite keypoints."""
        side = CHECK_SIZE if self.backend == "torch" else self.size
        clip = np.full((1, self.clip_len, side, side, 3), 127, np.uint8)
        out = self.predict(clip)
        if not (np.all(np.isfinite(out.coords)) and np.all(np.isfinite(out.confidence))):
            raise RuntimeError("model self-check: non-finite keypoints from a constant grey clip")

    def warm_up(self) -> float:
        """One full-size clip through the model (first-call allocations, kernel selection); seconds taken."""
        start = time.perf_counter()
        self.predict(np.zeros((1, self.clip_len, self.size, self.size, 3), np.uint8))
        return time.perf_counter() - start

    def _clips(self, images: Sequence[np.ndarray], crops: Sequence[CropTransform]
               ) -> tuple[np.ndarray, list[tuple[list[int], list[bool]]]]:
        """`n` frames seen through `crops` -> model input `clips (W, T, S, S, 3)` and its `clip_windows`."""
        warped = np.stack([crop.warp(image) for crop, image in zip(crops, images, strict=True)])  # (n, S, S, 3)
        windows = clip_windows(len(images), self.clip_len)
        return warped[np.array([frames for frames, _ in windows])], windows

    @staticmethod
    def _per_frame(out: ModelOutput, windows: list[tuple[list[int], list[bool]]], n: int) -> ModelOutput:
        """Window outputs `(W, T, K, 2)`, `(W, T, K)` -> per-frame `(n, K, 2)`, `(n, K)` from each frame's owner."""
        coords = np.empty((n, *out.coords.shape[2:]), np.float32)
        confidence = np.empty((n, out.confidence.shape[2]), np.float32)
        for w, (frames, counted) in enumerate(windows):
            for i, (f, owns) in enumerate(zip(frames, counted, strict=True)):
                if owns:
                    coords[f], confidence[f] = out.coords[w, i], out.confidence[w, i]
        return ModelOutput(coords=coords, confidence=confidence)

    async def _keypoints(self, images: Sequence[np.ndarray], crops: Sequence[CropTransform], predict: Predict,
                         timings: dict[str, float]) -> ModelOutput:
        """Per-frame model outputs `(n, K, 2)`, `(n, K)` for `n` frames seen through `crops`, in windows of T."""
        start = time.perf_counter()
        clips, windows = self._clips(images, crops)
        start = add_time(timings, "crop", start)
        out = await predict(clips)
        add_time(timings, "model", start)
        return self._per_frame(out, windows, len(images))

    def predict_keypoints(self, images: Sequence[np.ndarray], crops: Sequence[CropTransform]) -> ModelOutput:
        """`_keypoints` with the model run in this thread: normalised `coords (n, K, 2)`, `confidence (n, K)`."""
        clips, windows = self._clips(images, crops)
        return self._per_frame(self.predict(clips), windows, len(images))

    def crops_from_keypoints(self, coords: np.ndarray, crops: Sequence[CropTransform], camera: Camera
                             ) -> list[CropTransform]:
        """Second-pass crops: the box of each frame's keypoints `coords (n, K, 2)` (normalised in `crops`)."""
        return crops_around(to_original_pixels(coords, crops), camera.width, camera.height, self.size, self.margin)

    async def estimate(self, images: Sequence[np.ndarray], camera: Camera, boxes: np.ndarray | None = None,
                       predict: Predict | None = None) -> PoseEstimate:
        """Poses of `images` (RGB `(H, W, 3)`, the camera's size); `boxes (n, 4)` `(x0, y0, x1, y1)` pixels
        or None for the two-pass crop. `predict` defaults to running the model here."""
        predict = predict or self._predict_here
        timings: dict[str, float] = {}
        if self.cfg.data.crop == "full":  # a model trained on letterboxed full frames (the no-crop ablation)
            start = time.perf_counter()
            crops = [full_frame_crop(camera.width, camera.height, self.size)] * len(images)
        elif boxes is None:
            full = [full_frame_crop(camera.width, camera.height, self.size)] * len(images)
            first = await self._keypoints(images, full, predict, timings)
            start = time.perf_counter()
            crops = self.crops_from_keypoints(first.coords, full, camera)
        else:
            start = time.perf_counter()
            crops = [crop_from_bbox(box, self.size, self.margin) for box in np.asarray(boxes, np.float64)]
        add_time(timings, "crop", start)
        out = await self._keypoints(images, crops, predict, timings)
        start = time.perf_counter()
        poses = recover_poses(out.coords, crops, camera, self.keypoints.points, out.confidence)
        add_time(timings, "pnp", start)
        return PoseEstimate(poses=poses, crops=crops, timings=timings)

    def estimate_sync(self, images: Sequence[np.ndarray], camera: Camera, boxes: np.ndarray | None = None
                      ) -> PoseEstimate:
        """`estimate` with the model run in this thread (no event loop may be running in it)."""
        return asyncio.run(self.estimate(images, camera, boxes))
