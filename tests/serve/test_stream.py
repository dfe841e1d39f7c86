"""`WS /v1/stream` against the real Serve on loopback, through `talon.serve.client`: poses equal offline inference on
each causal window, cache on and off agree, bad frames and bad openings, disconnects, auth and every limit."""

from __future__ import annotations

import io
import time

import httpx
import numpy as np
import pytest
from PIL import Image

from talon.geometry.crop import CropTransform
from talon.model.pose import to_original_pixels
from talon.serve.client import StreamClient, StreamClosed
from talon.serve.requests import decode_image

from .serving import STREAM_LIMITS, TOKEN, T

pytestmark = pytest.mark.integration


def _crop(answer: dict) -> CropTransform:
    scale, ox, oy = answer["crop"]
    return CropTransform(scale=scale, offset=(ox, oy), size=128)


def _stream(url: str, clip, frames: int, **kwargs) -> list[dict]:
    with StreamClient(url, clip.camera_json(), **kwargs) as stream:
        assert stream.ready["type"] == "ready" and stream.ready["clip_len"] == T
        return [stream.send(clip.frames[i % len(clip.frames)]) for i in range(frames)]


def test_stream_poses_equal_offline_inference_on_each_causal_window(service, clip, local):
    answers = _stream(service.url, clip, len(clip.frames), box=clip.boxes[0].tolist())
    assert [a["type"] for a in answers] == ["pose"] * len(clip.frames)
    assert [a["index"] for a in answers] == list(range(len(clip.frames)))
    assert answers[0]["crop_source"] == "box" and {a["crop_source"] for a in answers[1:]} <= {"track", "detect"}
    assert {"decode", "crop", "prefix", "model", "pnp"} <= set(answers[-1]["timings_ms"])
    images = [decode_image(f, "frame", clip.camera) for f in clip.frames]
    crops = [_crop(a) for a in answers]
    for i, answer in enumerate(answers):
        window = [max(0, j) for j in range(i - T + 1, i + 1)]  # padded at the front with the first frame
        offline = local.predict_keypoints([images[j] for j in window], [crops[j] for j in window])
        want = to_original_pixels(offline.coords[-1:], [crops[i]])[0]
        got = np.array(answer["keypoints"])
        np.testing.assert_allclose(got[:, :2], want, atol=1e-3)
        np.testing.assert_allclose(got[:, 2], offline.confidence[-1], atol=1e-4)


def test_the_cache_off_gives_the_cached_keypoints(service, clip):
    boxes = clip.boxes.tolist()
    cached = _stream(service.url, clip, 8, box=boxes[0], options={"track": False, "min_confidence": 0.0})
    plain = _stream(service.url, clip, 8, box=boxes[0], options={"track": False, "cache": False})
    with StreamClient(service.url, clip.camera_json(), options={"cache": False}) as stream:
        assert stream.ready["cache"] is False
    for a, b in zip(cached, plain, strict=True):
        assert a["crop"] == b["crop"]
        # 1e-4 normalised, in original pixels: side / S per normalised unit / 2.
        tolerance = 1e-4 * 128 / 2 / a["crop"][0]
        np.testing.assert_allclose(np.array(a["keypoints"])[:, :2], np.array(b["keypoints"])[:, :2], atol=tolerance)
        assert "prefix" in a["timings_ms"] and "prefix" not in b["timings_ms"]


def _png(size: tuple[int, int]) -> bytes:
    out = io.BytesIO()
    Image.new("RGB", size).save(out, format="PNG")
    return out.getvalue()


def test_a_bad_frame_gets_an_error_and_the_session_goes_on(service, clip):
    with StreamClient(service.url, clip.camera_json()) as stream:
        assert stream.send(clip.frames[0])["index"] == 0
        bad = stream.send(b"not an image at all")
        assert bad == {"type": "error", "index": 1, "error": "frame: not a PNG or JPEG image"}
        wrong = stream.send(_png((64, 48)))
        assert wrong["type"] == "error" and wrong["index"] == 1
        assert wrong["error"] == (f"frame: image is 64x48, the camera says {clip.camera.width}x{clip.camera.height}")
        truncated = stream.send(clip.frames[1][: len(clip.frames[1]) // 2])
        assert truncated["type"] == "error" and truncated["error"].startswith("frame: cannot decode the image")
        assert stream.send("@@not base64@@")["error"].startswith("frame.frame: not valid base64")
        good = stream.send(clip.frames[1])
        assert good["type"] == "pose" and good["index"] == 1


def _streams(url: str) -> int:
    return httpx.get(f"{url}/healthz", timeout=30).json()["streams"]


def _wait_for_streams(url: str, count: int, timeout: float = 30.0) -> int:
    deadline = time.monotonic() + timeout
    while _streams(url) != count and time.monotonic() < deadline:
        time.sleep(0.2)
    return _streams(url)


def test_a_client_that_disconnects_frees_its_session(service, clip):
    first, second = StreamClient(service.url, clip.camera_json()), StreamClient(service.url, clip.camera_json())
    assert _streams(service.url) == 2
    first.send(clip.frames[0])
    first.ws.socket.close()  # gone without a close handshake
    second.close()
    assert _wait_for_streams(service.url, 0) == 0


def test_auth_on_and_off(service, clip):
    camera = clip.camera_json()
    StreamClient(service.url, camera).close()  # the open application needs no token
    for token in (None, "wrong"):
        with pytest.raises(StreamClosed) as closed:
            StreamClient(service.secure, camera, token=token)
        assert closed.value.code == 4401 and closed.value.reason == "authorization: missing or wrong bearer token"
    for in_message in (False, True):
        with StreamClient(service.secure, camera, token=TOKEN, token_in_message=in_message) as stream:
            assert stream.send(clip.frames[0])["type"] == "pose"


def test_a_bad_opening_message_closes_the_session_with_the_field(service, clip):
    camera = clip.camera_json()
    with pytest.raises(StreamClosed) as closed:
        StreamClient(service.url, {**camera, "K": [[1.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]})
    assert closed.value.code == 4400 and closed.value.reason.startswith("opening.camera.K[0]: ")
    with pytest.raises(StreamClosed) as closed:
        StreamClient(service.url, camera, options={"min_confidence": 2})
    assert closed.value.code == 4400 and "opening.options.min_confidence" in closed.value.reason
    with pytest.raises(StreamClosed) as closed:
        StreamClient(service.url, camera, box=[10.0, 10.0, 5.0, 20.0])
    assert closed.value.code == 4400 and closed.value.reason.startswith("opening.box: needs x0 < x1")
    assert _wait_for_streams(service.url, 0) == 0


def test_the_limits_close_the_session_with_their_code(service, clip):
    camera = clip.camera_json()
    with StreamClient(service.url, camera) as stream, pytest.raises(StreamClosed) as closed:  # bytes per frame
        stream.send(b"\0" * int(STREAM_LIMITS["stream_max_frame_mb"] * 1e6 + 1))
    assert closed.value.code == 4413 and closed.value.reason.startswith("frame: 200001 bytes, more than the limit")
    frames = STREAM_LIMITS["stream_max_frames"]
    with StreamClient(service.url, camera) as stream:  # frames per session
        answers = [stream.send(clip.frames[i % len(clip.frames)]) for i in range(frames)]
        assert [a["index"] for a in answers] == list(range(frames))
        with pytest.raises(StreamClosed) as closed:
            stream.send(clip.frames[0])
    assert closed.value.code == 4429 and closed.value.reason.startswith(f"frames: the session limit of {frames}")
    with StreamClient(service.url, camera) as stream:  # idle timeout
        time.sleep(STREAM_LIMITS["stream_idle_s"] + 1.0)
        with pytest.raises(StreamClosed) as closed:
            stream.send(clip.frames[0])
    idle = STREAM_LIMITS["stream_idle_s"]
    assert closed.value.code == 4408 and closed.value.reason == f"idle: no message for {idle:g} s"
    assert _wait_for_streams(service.url, 0) == 0
    sessions = [StreamClient(service.url, camera) for _ in range(STREAM_LIMITS["stream_max_sessions"])]
    try:  # sessions per replica
        with pytest.raises(StreamClosed) as closed:
            StreamClient(service.url, camera)
        assert closed.value.code == 4429
        assert closed.value.reason == f"sessions: this replica already holds {len(sessions)} streams"
    finally:
        for s in sessions:
            s.close()
    assert _wait_for_streams(service.url, 0) == 0
