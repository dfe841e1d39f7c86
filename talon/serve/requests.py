"""A `POST /v1/pose` HTTP request -> decoded RGB frames, the camera and optional boxes, or a `RequestError`.

Two encodings carry the same fields: JSON (`PoseRequest`, frames as base64) and multipart/form-data (a
`frames` file part per image, a `camera` JSON part, an optional `boxes` JSON part), as `curl -F` sends them.
Every problem is a `RequestError` naming the field: 413 for a body over the limit, 400 for bytes that do not
decode (base64, image, malformed JSON or multipart), 422 for well-formed values that are wrong (types, frame
count, image size against the camera, non-finite or singular `K`, boxes).
"""

from __future__ import annotations

import asyncio
import base64
import binascii
import io
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import numpy as np
from PIL import Image, UnidentifiedImageError
from pydantic import TypeAdapter, ValidationError
from starlette.datastructures import UploadFile
from starlette.exceptions import HTTPException
from starlette.formparsers import MultiPartException
from starlette.requests import Request

from talon.geometry.camera import Camera
from talon.serve.schemas import Box, CameraIn, PoseRequest

FORMATS = ("PNG", "JPEG")
BOXES = TypeAdapter(list[Box])


class RequestError(Exception):
    """A bad request: HTTP `status` and `(field, message)` problems."""

    def __init__(self, status: int, problems: list[tuple[str, str]]) -> None:
        super().__init__("; ".join(f"{f}: {m}" for f, m in problems))
        self.status = status
        self.problems = problems

    @classmethod
    def one(cls, status: int, field: str, message: str) -> RequestError:
        return cls(status, [(field, message)])

    @classmethod
    def from_validation(cls, err: ValidationError, prefix: str = "") -> RequestError:
        """pydantic errors -> 422 problems with dotted fields (`camera.K[0][1]`); malformed JSON -> 400."""
        problems, status = [], 422
        for e in err.errors(include_url=False):
            field = prefix
            for part in e["loc"]:
                field += f"[{part}]" if isinstance(part, int) else f"{'.' if field else ''}{part}"
            problems.append((field or "body", e["msg"].removeprefix("Value error, ")))
            status = 400 if e["type"] == "json_invalid" else status
        return cls(status, problems)


@dataclass(frozen=True)
class Limits:
    max_frames: int
    max_payload_bytes: int
    decode_threads: int = 1  # the frames of one request decoded at once (the replica's CPUs)


@dataclass
class PoseInput:
    """`images` RGB `(H, W, 3)` uint8 in time order, the camera, `boxes (n, 4)` or None; `decode_s` seconds."""

    images: list[np.ndarray]
    camera: Camera
    boxes: np.ndarray | None
    decode_s: float


async def read_body(request: Request, limit: int) -> bytes:
    """The whole body, refusing (413) a declared or actual size over `limit` bytes before buffering more."""
    declared = request.headers.get("content-length")
    if declared is not None and declared.isdigit() and int(declared) > limit:
        raise RequestError.one(413, "body", f"{int(declared)} bytes, more than the limit of {limit} bytes")
    chunks, size = [], 0
    async for chunk in request.stream():
        size += len(chunk)
        if size > limit:
            raise RequestError.one(413, "body", f"more than the limit of {limit} bytes")
        chunks.append(chunk)
    return b"".join(chunks)


def decode_image(data: bytes, field: str, camera: Camera) -> np.ndarray:
    """PNG / JPEG bytes -> RGB `(H, W, 3)` uint8; the size is checked against the camera before decoding."""
    try:
        with Image.open(io.BytesIO(data)) as img:
            if img.format not in FORMATS:
                raise RequestError.one(400, field, f"a {img.format} image; PNG or JPEG expected")
            if img.size != (camera.width, camera.height):
                raise RequestError.one(422, field, f"image is {img.size[0]}x{img.size[1]}, the camera says "
                                       f"{camera.width}x{camera.height}")
            img.load()  # decodes; a truncated file raises here
            return np.asarray(img.convert("RGB"))
    except UnidentifiedImageError as err:
        raise RequestError.one(400, field, "not a PNG or JPEG image") from err
    except (OSError, SyntaxError, ValueError, Image.DecompressionBombError) as err:
        raise RequestError.one(400, field, f"cannot decode the image: {err}") from err


def decode_frames(frames: list[bytes], camera: Camera, threads: int = 1) -> list[np.ndarray]:
    """`decode_image` of each posted frame (`frames[i]` in errors), on up to `threads` threads at once (Pillow
    decodes without the GIL); a bad frame raises as it would alone, the first bad one in order."""
    def decode(item: tuple[int, bytes]) -> np.ndarray:
        return decode_image(item[1], f"frames[{item[0]}]", camera)

    if threads <= 1 or len(frames) <= 1:
        return [decode(item) for item in enumerate(frames)]
    with ThreadPoolExecutor(min(threads, len(frames)), thread_name_prefix="talon-decode") as pool:
        return list(pool.map(decode, enumerate(frames)))


def b64_bytes(text: str, field: str) -> bytes:
    """Base64 text (a `data:` URL prefix allowed) -> bytes, or a 400 naming `field`."""
    if text.startswith("data:"):
        text = text.partition(",")[2]
    try:
        return base64.b64decode(text, validate=True)
    except (binascii.Error, ValueError) as err:
        raise RequestError.one(400, field, f"not valid base64: {err}") from err


def check_boxes(boxes: list[list[float]], frames: int, camera: Camera) -> np.ndarray:
    """`(n, 4)` boxes, one per frame, finite, positive size, overlapping the image."""
    if len(boxes) != frames:
        raise RequestError.one(422, "boxes", f"{len(boxes)} boxes for {frames} frames")
    out = np.asarray(boxes, np.float64)
    for i, (x0, y0, x1, y1) in enumerate(out):
        if not np.all(np.isfinite(out[i])):
            raise RequestError.one(422, f"boxes[{i}]", "contains NaN or inf")
        if not (x1 > x0 and y1 > y0):
            raise RequestError.one(422, f"boxes[{i}]", f"needs x0 < x1 and y0 < y1, got {out[i].tolist()}")
        if x1 < 0 or y1 < 0 or x0 > camera.width - 1 or y0 > camera.height - 1:
            raise RequestError.one(422, f"boxes[{i}]", f"{out[i].tolist()} lies outside the "
                                   f"{camera.width}x{camera.height} image")
    return out


def _pose_input(frames: list[bytes], camera: Camera, boxes: list[list[float]] | None, limits: Limits
                ) -> PoseInput:
    if len(frames) > limits.max_frames:
        raise RequestError.one(422, "frames", f"{len(frames)} frames, at most {limits.max_frames} per request")
    checked = None if boxes is None else check_boxes(boxes, len(frames), camera)
    start = time.perf_counter()
    images = decode_frames(frames, camera, limits.decode_threads)
    return PoseInput(images=images, camera=camera, boxes=checked, decode_s=time.perf_counter() - start)


def parse_json(body: bytes, limits: Limits) -> PoseInput:
    try:
        req = PoseRequest.model_validate_json(body)
    except ValidationError as err:
        raise RequestError.from_validation(err) from err
    if len(req.frames) > limits.max_frames:  # before decoding any base64
        raise RequestError.one(422, "frames", f"{len(req.frames)} frames, at most {limits.max_frames} per request")
    frames = [b64_bytes(text, f"frames[{i}]") for i, text in enumerate(req.frames)]
    return _pose_input(frames, req.camera.camera, req.boxes, limits)


async def _text(value: str | UploadFile) -> str | bytes:
    return await value.read() if isinstance(value, UploadFile) else value


async def parse_multipart(request: Request, body: bytes, limits: Limits) -> PoseInput:
    async def receive() -> dict:
        return {"type": "http.request", "body": body, "more_body": False}

    try:  # parse the already size-checked body; a part limit keeps JSON parts small
        form = await Request(request.scope, receive).form(max_files=limits.max_frames + 1, max_fields=8)
    except (MultiPartException, HTTPException) as err:
        raise RequestError.one(400, "body", f"malformed multipart/form-data: {getattr(err, 'detail', err)}") from err
    frames = form.getlist("frames")
    if not frames:
        raise RequestError.one(422, "frames", "no `frames` file parts")
    if not all(isinstance(f, UploadFile) for f in frames):
        raise RequestError.one(422, "frames", "every `frames` part must be a file (curl -F frames=@image.png)")
    if "camera" not in form:
        raise RequestError.one(422, "camera", "missing JSON part (curl -F camera=@camera.json)")
    try:
        camera = CameraIn.model_validate_json(await _text(form["camera"])).camera
    except ValidationError as err:
        raise RequestError.from_validation(err, prefix="camera") from err
    try:
        boxes = BOXES.validate_json(await _text(form["boxes"])) if "boxes" in form else None
    except ValidationError as err:
        raise RequestError.from_validation(err, prefix="boxes") from err
    return await asyncio.to_thread(_pose_input, [await f.read() for f in frames], camera, boxes, limits)


async def parse_pose_request(request: Request, limits: Limits) -> PoseInput:
    """Read and check a `POST /v1/pose` request (JSON or multipart/form-data)."""
    body = await read_body(request, limits.max_payload_bytes)
    kind = request.headers.get("content-type", "application/json").split(";")[0].strip().lower()
    if kind == "application/json":  # decoding runs in a thread: the replica's event loop keeps serving
        return await asyncio.to_thread(parse_json, body, limits)
    if kind == "multipart/form-data":
        return await parse_multipart(request, body, limits)
    raise RequestError.one(415, "content-type", f"{kind!r}; send application/json or multipart/form-data")
