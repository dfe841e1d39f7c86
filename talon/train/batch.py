"""A Ray Data clip batch (`talon.data.clips`: numpy columns, `(B, T, ...)`) as the training loop's tensors, and
its predictions as poses: the model's inputs and targets, the dense labels in the frame the loss asks for, and
PnP in each frame's original camera.
"""

from __future__ import annotations

import numpy as np
import torch

from talon.data.dense import to_body_frame
from talon.geometry.camera import Camera
from talon.geometry.crop import CropTransform, denormalize, normalize, turn
from talon.model.pose import FramePose, recover_poses


def to_tensors(batch: dict[str, np.ndarray], device: torch.device) -> tuple[torch.Tensor, ...]:
    """Ray Data numpy batch -> clip `(B, T, 3, S, S)` float in [0, 1], keypoints `(B, T, K, 2)`, visibility."""
    # Ray Data hands out read-only views of its object store; copy once into memory torch may own.
    clip = torch.from_numpy(batch["image"].copy()).to(device).permute(0, 1, 4, 2, 3).float().div_(255.0)
    keypoints = torch.from_numpy(batch["keypoints"].copy()).to(device)
    visibility = torch.from_numpy(batch["visibility"].copy()).to(device)
    return clip, keypoints, visibility


def dense_labels(batch: dict[str, np.ndarray], device: torch.device, frame: str) -> torch.Tensor | None:
    """The batch's encoded dense labels `(B, T, S, S, 4)` uint8, if its shards carry them, with normals in the
    `frame` of `loss.dense_frame` (the shards hold camera-frame ones)."""
    if "dense" not in batch:
        return None
    # A read-only view of Ray Data's object store: copied, or turned into a new array, before torch owns it.
    dense = batch["dense"].copy() if frame == "camera" else to_body_frame(batch["dense"], batch["q"], batch["rotation"])
    return torch.from_numpy(dense).to(device)


def batch_poses(coords: np.ndarray, confidence: np.ndarray, batch: dict[str, np.ndarray], keypoints_3d: np.ndarray,
                size: int) -> list[list[FramePose]]:
    """PnP for every frame of a clip batch: coords `(B, T, K, 2)` normalised -> `[B][T]` poses, using each
    frame's stored crop transform, its augmentation's turn (`rotation`, undone first) and original camera."""
    n_clips, frames = coords.shape[:2]
    coords = np.stack([normalize(turn(denormalize(c, size), -float(a), size), size)
                       for c, a in zip(coords.reshape(-1, *coords.shape[2:]), batch["rotation"].ravel(), strict=True)])
    crops = [CropTransform.from_array(c, size) for c in batch["crop"].reshape(-1, 3)]
    cams = [Camera(K=k.reshape(3, 3), width=int(wh[0]), height=int(wh[1]), dist=d)
            for k, d, wh in zip(batch["K"].reshape(-1, 9), batch["dist"].reshape(-1, 5),
                                batch["image_size"].reshape(-1, 2), strict=True)]
    poses = recover_poses(coords, crops, cams, keypoints_3d, confidence)
    return [poses[b * frames:(b + 1) * frames] for b in range(n_clips)]
