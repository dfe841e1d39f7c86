"""Keypoint sources derived from ground truth, so cropping, PnP, metrics and files can be checked against closed
forms: the projections of a known pose (the label pose, or one offset from it) in each frame's crop."""

from __future__ import annotations

import numpy as np

from talon.data.formats.base import Sequence
from talon.geometry.camera import project
from talon.geometry.crop import CropTransform, normalize
from talon.geometry.rotations import quat_to_matrix
from talon.inference import ModelOutput


class Oracle:
    """`KeypointSource` of `sequence`: projections of `R_offset @ R_gt`, `t_gt * scale` (defaults: the label
    pose); counts its calls (one per model pass)."""

    def __init__(self, sequence: Sequence, points: np.ndarray, rotation_offset: np.ndarray | None = None,
                 scale: float = 1.0) -> None:
        self.sequence, self.points = sequence, points
        self.rotation_offset = np.eye(3) if rotation_offset is None else rotation_offset
        self.scale = scale
        self.calls = 0

    def pose(self, f: int) -> tuple[np.ndarray, np.ndarray]:
        frame = self.sequence.frames[f]
        return self.rotation_offset @ quat_to_matrix(frame.q), frame.t * self.scale

    def __call__(self, frames: list[int], crops: list[CropTransform]) -> ModelOutput:
        self.calls += 1
        coords = []
        for f, crop in zip(frames, crops, strict=True):
            R, t = self.pose(f)
            coords.append(normalize(crop.forward(project(self.points, R, t, self.sequence.camera)), crop.size))
        coords = np.array(coords)  # (T, K, 2), float64 so PnP sees exact projections
        return ModelOutput(coords=coords, confidence=np.ones(coords.shape[:2]))
