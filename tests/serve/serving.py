"""What the pose-service tests share: the test model's constants, the clip they post, png conversion."""

from __future__ import annotations

import base64
import io
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from PIL import Image

from talon.geometry.camera import Camera

T = 4  # the tiny preset's clip length
TOKEN = "serve-test-token"
MAX_FRAMES = 12
MAX_PAYLOAD_MB = 2.0
# Small stream limits, so the tests can reach each one.
STREAM_LIMITS = {"stream_max_frames": 20, "stream_idle_s": 4.0, "stream_max_sessions": 3, "stream_max_frame_mb": 0.2}


@dataclass(frozen=True)
class Trained:
    checkpoint: Path
    tracking_uri: str
    version: str


@dataclass(frozen=True)
class Clip:
    """Encoded frames (the dataset's JPEG files), their camera and true boxes."""

    frames: list[bytes]
    camera: Camera
    boxes: np.ndarray

    def camera_json(self) -> dict:
        c = self.camera
        return {"K": c.K.tolist(), "dist": c.dist.tolist(), "width": c.width, "height": c.height}

    def payload(self, boxes: bool = True, frames: slice = slice(None)) -> dict:
        body = {"frames": [base64.b64encode(f).decode() for f in self.frames[frames]], "camera": self.camera_json()}
        if boxes:
            body["boxes"] = self.boxes[frames].tolist()
        return body


def png(jpeg: bytes) -> bytes:
    out = io.BytesIO()
    Image.open(io.BytesIO(jpeg)).save(out, format="PNG")
    return out.getvalue()


@dataclass(frozen=True)
class Service:
    url: str  # the open application (no token), models:/talon@champion
    secure: str  # the same model from its checkpoint folder, TALON_API_TOKEN set
