"""Request and response schemas of the pose API (pydantic; they are also the OpenAPI documentation at `/docs`).

Conventions: pixels follow OpenCV (the centre of pixel (0, 0) is at (0, 0)); pose is body -> camera with the
quaternion scalar-last `(x, y, z, w)`, `w >= 0`, and the translation in metres.
"""

from __future__ import annotations

import math
from typing import Annotated, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, PrivateAttr, model_validator

from talon.geometry.camera import Camera, CameraError
from talon.inference.online import MIN_CONFIDENCE
from talon.model.pose import FramePose

MAX_IMAGE_SIDE = 16384  # pixels; larger cameras are refused before any image is decoded

Row3 = Annotated[list[float], Field(min_length=3, max_length=3)]
Box = Annotated[list[float], Field(min_length=4, max_length=4, description="[x0, y0, x1, y1] in pixels")]


class CameraIn(BaseModel):
    """The camera the frames were taken with: intrinsics, OpenCV distortion and the image size."""

    model_config = ConfigDict(extra="forbid")

    K: list[Row3] = Field(min_length=3, max_length=3, description="3x3 intrinsics in pixels, row-major",
                          examples=[[[1258.6, 0, 640], [0, 1258.6, 360], [0, 0, 1]]])
    dist: list[float] = Field(default_factory=list, max_length=5, description="(k1, k2, p1, p2, k3), may be shorter")
    width: int = Field(gt=0, le=MAX_IMAGE_SIDE, description="image width in pixels")
    height: int = Field(gt=0, le=MAX_IMAGE_SIDE, description="image height in pixels")
    _camera: Camera | None = PrivateAttr(default=None)

    @model_validator(mode="after")
    def _valid_intrinsics(self) -> CameraIn:
        try:
            self._camera = Camera(K=self.K, width=self.width, height=self.height, dist=self.dist)
        except CameraError as err:
            raise ValueError(str(err)) from err
        return self

    @property
    def camera(self) -> Camera:
        assert self._camera is not None  # set by the validator
        return self._camera


class PoseRequest(BaseModel):
    """`POST /v1/pose` as JSON. The same fields as multipart/form-data: `frames` image files, `camera` and
    optional `boxes` JSON parts."""

    model_config = ConfigDict(extra="forbid")

    frames: list[str] = Field(min_length=1, description="base64 PNG or JPEG images (a `data:` URL prefix is "
                              "allowed), in time order, all of the camera's size")
    camera: CameraIn
    boxes: list[Box] | None = Field(default=None, description="one box per frame around the spacecraft; without "
                                    "boxes the crop comes from a first pass over the full frames")


class FramePoseOut(BaseModel):
    q: list[float] = Field(description="rotation body -> camera, quaternion (x, y, z, w), w >= 0")
    t: list[float] = Field(description="translation body -> camera in metres")
    keypoints: list[list[float]] = Field(description="[u, v, confidence] per keypoint, original image pixels")
    reprojection_error_px: float | None = Field(description="RMS reprojection error of the PnP points; null if "
                                                "PnP failed")
    pnp_ok: bool


def frame_pose_body(pose: FramePose) -> dict:
    """The `FramePoseOut` fields of one recovered pose, as JSON values."""
    error = pose.reprojection_error_px
    return {"q": pose.q.tolist(), "t": pose.t.tolist(),
            "keypoints": np.column_stack([pose.keypoints_px, pose.confidence]).tolist(),
            "reprojection_error_px": error if math.isfinite(error) else None, "pnp_ok": bool(pose.ok)}


class ModelRef(BaseModel):
    name: str
    version: str | None
    uri: str


class PoseResponse(BaseModel):
    model: ModelRef
    frames: list[FramePoseOut]
    timings_ms: dict[str, float] = Field(description="server-side milliseconds per stage (decode, crop, model "
                                         "including the batching wait, pnp)")


class KeypointModelOut(BaseModel):
    names: list[str]
    points_3d: list[list[float]] = Field(description="body frame, metres")
    diameter: float


class ModelInfo(BaseModel):
    model: ModelRef
    keypoints: KeypointModelOut
    input_size: int = Field(description="side S of the square crops the model sees")
    clip_len: int = Field(description="frames T per model window")
    backbone: str
    adapter: dict[str, str | int]
    backend: str = Field(description="torch (the checkpoint) or onnx / onnx-int8 (its export in onnxruntime)")
    precision: str
    max_frames: int
    max_payload_bytes: int
    crop_without_boxes: str


class Problem(BaseModel):
    field: str
    message: str


class ErrorResponse(BaseModel):
    detail: list[Problem]


class StreamOptions(BaseModel):
    """Options of one streaming session."""

    model_config = ConfigDict(extra="forbid")

    cache: bool = Field(default=True, description="reuse each frame's prefix tokens in the next T - 1 windows "
                        "(same poses to float rounding; off runs the prefix blocks on the whole window each time)")
    track: bool = Field(default=True, description="crop each frame around the previous poses' reprojected box; "
                        "off detects every frame on the full frame")
    min_confidence: float = Field(default=MIN_CONFIDENCE, ge=0.0, le=1.0, description="mean keypoint confidence "
                                  "below which a tracked frame is detected again on the full frame")


class StreamOpen(BaseModel):
    """The opening message of `WS /v1/stream` (JSON text)."""

    model_config = ConfigDict(extra="forbid")

    camera: CameraIn
    box: Box | None = Field(default=None, description="box around the spacecraft in the first frame; without it "
                            "the first frame is detected on the full frame")
    token: str | None = Field(default=None, description="the bearer token, for clients (browsers) that cannot "
                              "send an Authorization header on a WebSocket")
    options: StreamOptions = StreamOptions()


class StreamFrame(BaseModel):
    """A frame sent as JSON text (a binary message holds the image file itself)."""

    model_config = ConfigDict(extra="forbid")

    frame: str = Field(description="base64 PNG or JPEG of the camera's size (a `data:` URL prefix is allowed)")
    box: Box | None = Field(default=None, description="box around the spacecraft in this frame, if known")


class StreamPose(FramePoseOut):
    """The answer to one frame."""

    type: Literal["pose"]
    index: int = Field(description="0-based index of the frame in the session")
    crop: list[float] = Field(description="the crop the frame was seen through: scale, offset x, offset y "
                              "(original -> crop pixels)")
    crop_source: str = Field(description="box (given), track (previous poses), detect (full-frame pass) or full "
                             "(a model trained on full frames)")
    timings_ms: dict[str, float]


class StreamError(BaseModel):
    """A frame that could not be answered; the session goes on."""

    type: Literal["error"]
    index: int = Field(description="the index the frame would have had")
    error: str = Field(description="the field and the problem")
