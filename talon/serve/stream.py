"""`WS /v1/stream`: a streaming pose session, one `talon.inference.online.OnlineSession` per connection, on the replica
that accepted it (a WebSocket stays on one replica for its life).

Protocol (every server message is a JSON object with a `type`):
1. The client opens the socket (`Authorization: Bearer <token>` when the replica has a token; browsers, which
   cannot set that header, put `token` in the opening message instead) and sends one JSON `StreamOpen`:
   the camera, an optional initial box and session options.
2. The server answers `ready` (`StreamReady`: the session id, T, whether the token cache is on, the limits).
3. The client sends frames: binary messages holding a PNG or JPEG, or JSON `StreamFrame` (base64, with an
   optional box). Each frame is answered at once: `pose` (`StreamPose`: the fields of one frame of
   `/v1/pose`, plus the frame's index, crop and timings), or `error` (`StreamError`) for a frame that is not
   an image or has the wrong size; the session goes on after an error.
The server closes the socket with one of `CLOSE_CODES` and a reason that names the problem.
"""

from __future__ import annotations

import asyncio
import hmac
import logging
import time
import uuid
from dataclasses import dataclass

import numpy as np
from fastapi import WebSocket, WebSocketDisconnect
from pydantic import ValidationError

from talon.inference import PoseEstimator
from talon.inference.online import OnlineFrame, OnlineSession
from talon.serve.requests import RequestError, b64_bytes, check_boxes, decode_image
from talon.serve.schemas import StreamFrame, StreamOpen, frame_pose_body

logger = logging.getLogger("ray.serve")

# Application close codes (4000-4999), each the HTTP status of the same problem plus 4000.
CLOSE_CODES = {"bad_open": 4400, "unauthorized": 4401, "idle": 4408, "too_large": 4413, "busy": 4429,
               "frame_limit": 4429}
MAX_REASON = 123  # bytes a WebSocket close reason may hold


@dataclass(frozen=True)
class StreamLimits:
    max_frame_bytes: int
    max_frames: int
    idle_s: float
    max_sessions: int


class Closing(Exception):
    """End the session with close `code` and `reason`."""

    def __init__(self, kind: str, reason: str) -> None:
        super().__init__(reason)
        self.code = CLOSE_CODES[kind]
        self.reason = reason.encode()[:MAX_REASON].decode(errors="ignore")


class StreamHub:
    """The replica's streams: the shared estimator, the limits, the token, and the sessions open now."""

    def __init__(self, estimator: PoseEstimator, limits: StreamLimits, token: str | None, model: dict) -> None:
        self.estimator, self.limits, self.token, self.model = estimator, limits, token, model
        self.sessions: set[str] = set()

    async def serve(self, websocket: WebSocket) -> None:
        """Run one connection from accept to close."""
        await websocket.accept()
        session_id = uuid.uuid4().hex[:12]
        try:
            if len(self.sessions) >= self.limits.max_sessions:
                raise Closing("busy", f"sessions: this replica already holds {self.limits.max_sessions} streams")
            self.sessions.add(session_id)
            opening, box = await self._opening(websocket)
            session = OnlineSession(self.estimator, opening.camera.camera, cache=opening.options.cache,
                                    track=opening.options.track, min_confidence=opening.options.min_confidence)
            await websocket.send_json({"type": "ready", "session": session_id, "model": self.model,
                                       "clip_len": self.estimator.clip_len, "cache": session.cache,
                                       "limits": {"max_frame_bytes": self.limits.max_frame_bytes,
                                                  "max_frames": self.limits.max_frames,
                                                  "idle_s": self.limits.idle_s}})
            logger.info("stream %s open (%d on this replica)", session_id, len(self.sessions))
            await self._frames(websocket, session, box)
        except Closing as err:
            await _close(websocket, err.code, err.reason)
        except WebSocketDisconnect:
            pass
        finally:
            self.sessions.discard(session_id)
            logger.info("stream %s closed (%d left on this replica)", session_id, len(self.sessions))

    async def _receive(self, websocket: WebSocket) -> dict:
        """The next message, or `Closing` after `idle_s` without one; a client's close raises `WebSocketDisconnect`."""
        try:
            message = await asyncio.wait_for(websocket.receive(), self.limits.idle_s)
        except TimeoutError as err:
            raise Closing("idle", f"idle: no message for {self.limits.idle_s:g} s") from err
        if message["type"] == "websocket.disconnect":
            raise WebSocketDisconnect(message.get("code", 1000))
        return message

    async def _opening(self, websocket: WebSocket) -> tuple[StreamOpen, np.ndarray | None]:
        """The checked opening message and its box `(4,)` (or None)."""
        message = await self._receive(websocket)
        text = message.get("text")
        if text is None:
            raise Closing("bad_open", "opening: expected a JSON text message (camera, box, options)")
        try:
            opening = StreamOpen.model_validate_json(text)
        except ValidationError as err:
            field, problem = RequestError.from_validation(err, prefix="opening").problems[0]
            raise Closing("bad_open", f"{field}: {problem}") from err
        if self.token is not None:
            header = websocket.headers.get("authorization", "")
            given = header.removeprefix("Bearer ").strip() if header.startswith("Bearer ") else opening.token or ""
            if not hmac.compare_digest(given.encode(), self.token.encode()):
                raise Closing("unauthorized", "authorization: missing or wrong bearer token")
        if opening.box is None:
            return opening, None
        try:
            return opening, check_boxes([opening.box], 1, opening.camera.camera)[0]
        except RequestError as err:
            raise Closing("bad_open", f"opening.box: {err.problems[0][1]}") from err

    async def _frames(self, websocket: WebSocket, session: OnlineSession, box: np.ndarray | None) -> None:
        """Answer frames until the client leaves, a limit is reached or the socket idles."""
        while True:
            message = await self._receive(websocket)
            if session.index >= self.limits.max_frames:
                raise Closing("frame_limit", f"frames: the session limit of {self.limits.max_frames} frames is "
                              "reached; open a new session")
            payload = message.get("bytes") if message.get("bytes") is not None else message.get("text", "")
            if len(payload) > self.limits.max_frame_bytes:
                raise Closing("too_large", f"frame: {len(payload)} bytes, more than the limit of "
                              f"{self.limits.max_frame_bytes} bytes")
            try:
                answer = await asyncio.to_thread(self._answer, session, payload, box)
            except RequestError as err:
                field, problem = err.problems[0]
                await websocket.send_json({"type": "error", "index": session.index, "error": f"{field}: {problem}"})
                continue
            box = None  # the opening box crops the first frame only; the track takes over
            await websocket.send_json(answer)

    def _answer(self, session: OnlineSession, payload: bytes | str, box: np.ndarray | None) -> dict:
        """Decode one frame message and push it through the session (in a worker thread)."""
        start = time.perf_counter()
        camera = session.camera
        if isinstance(payload, bytes):
            data = payload
        else:
            try:
                frame = StreamFrame.model_validate_json(payload)
            except ValidationError as err:
                raise RequestError.from_validation(err, prefix="frame") from err
            data = b64_bytes(frame.frame, "frame.frame")
            if frame.box is not None:
                box = check_boxes([frame.box], 1, camera)[0]
        image = decode_image(data, "frame", camera)
        decode_s = time.perf_counter() - start
        return pose_message(session.push(image, box), decode_s)


def pose_message(frame: OnlineFrame, decode_s: float) -> dict:
    """The `pose` answer of one frame (`StreamPose`)."""
    timings = {"decode": decode_s, **frame.timings}
    return {"type": "pose", "index": frame.index, **frame_pose_body(frame.pose), "crop": frame.crop.to_array().tolist(),
            "crop_source": frame.crop_source, "timings_ms": {k: 1000.0 * v for k, v in timings.items()}}


async def _close(websocket: WebSocket, code: int, reason: str) -> None:
    try:
        await websocket.close(code=code, reason=reason)
    except (RuntimeError, WebSocketDisconnect):  # the client is already gone
        pass

