"""A stand-in keypoint network for tests that need exact keypoints from images: keypoint `k` is drawn as a
disc of its own colour, and `BlobKeypoints` reads it back as that colour's centroid. Shared by the inference
and evaluation tests (pytest puts this folder on `sys.path` through its conftest)."""

from __future__ import annotations

import cv2
import numpy as np
import torch

from talon.data.formats.base import KeypointModel
from talon.geometry.camera import Camera

# An asymmetric box (8 corners) and an antenna (2 points): 10 non-coplanar keypoints, metres, body frame.
CORNERS = np.array([[x, y, z] for x in (-0.5, 0.5) for y in (-0.3, 0.3) for z in (-0.2, 0.2)])
POINTS = np.vstack([CORNERS, [[0.0, 0.0, 0.6], [0.7, 0.2, 0.0]]])
KEYPOINTS = KeypointModel(points=POINTS, names=tuple(f"kp{i}" for i in range(len(POINTS))), diameter=1.5)
CAMERA = Camera(K=np.array([[300.0, 0, 159.5], [0, 300.0, 89.5], [0, 0, 1]]), width=320, height=180,
                dist=np.array([-0.05, 0.01, 0.0, 0.0, 0.0]))
RADIUS = 4.0


class BlobKeypoints(torch.nn.Module):
    """A stand-in for the network that reads keypoint `k` as the centroid of the pixels whose green/red ratio is
    `(k + 1) / (K + 1)` (blurring and resampling against black keep the ratio), so crop and PnP can be checked
    against a known pose. Same interface as `TalonModel.forward`: coords `(B, T, K, 2)` (also its read-out
    `keypoints`), confidence `(B, T, K)`."""

    def __init__(self, k: int) -> None:
        super().__init__()
        self.k = k

    def forward(self, clip: torch.Tensor):
        clip = clip.float()
        red, green = clip[:, :, 0], clip[:, :, 1]  # (B, T, S, S)
        size = clip.shape[-1]
        label = torch.round(green / red.clamp(min=1e-3) * (self.k + 1) - 1)
        weight = red * (red > 40 / 255)
        grid = torch.arange(size, dtype=torch.float32)
        coords, conf = [], []
        for k in range(self.k):
            w = weight * (label == k)
            mass = w.sum(dim=(-2, -1)).clamp(min=1e-9)
            u = (w * grid).sum(dim=(-2, -1)) / mass
            v = (w * grid[:, None]).sum(dim=(-2, -1)) / mass
            coords.append(torch.stack([u, v], dim=-1))
            conf.append((mass > 1e-6).float())
        coords = (2 * torch.stack(coords, dim=2) + 1) / size - 1  # crop pixels -> DSNT [-1, 1]
        return type("Out", (), {"coords": coords, "keypoints": coords, "confidence": torch.stack(conf, dim=2)})


def render(uv: np.ndarray, camera: Camera = CAMERA) -> np.ndarray:
    """Black RGB frame with keypoint `k` as an anti-aliased disc of colour (255, 255 (k + 1) / (K + 1), 0)."""
    image = np.zeros((camera.height, camera.width, 3), np.uint8)
    k = len(uv)
    for i, (u, v) in enumerate(uv):
        colour = (255, 255 * (i + 1) / (k + 1), 0)
        cv2.circle(image, (round(u * 16), round(v * 16)), round(RADIUS * 16), colour, -1, cv2.LINE_AA, shift=4)
    return image
