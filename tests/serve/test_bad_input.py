"""Bad input on each endpoint of the shared service (`/v1/pose`, `/v1/stream`, `/v1/model`): the HTTP status or
the WebSocket close code and message name the problem, and the next good request on the same endpoint succeeds.
The case table of the command lines is `tests/test_bad_input.py`."""

from __future__ import annotations

import json

import httpx
import pytest
from websockets.exceptions import ConnectionClosed
from websockets.sync.client import connect

from talon.serve.client import StreamClient, StreamClosed, stream_url

from .serving import TOKEN, T

pytestmark = pytest.mark.integration


def _good_pose(url: str, clip) -> None:
    r = httpx.post(f"{url}/v1/pose", json=clip.payload(frames=slice(0, T)), timeout=60)
    assert r.status_code == 200 and len(r.json()["frames"]) == T, r.text[:500]


def test_pose_bad_requests_get_their_status_and_the_next_one_is_answered(service, clip):
    good = clip.payload(frames=slice(0, 2))
    cases = [  # (case, method, httpx kwargs, status, words in the body)
        ("missing camera", "POST", {"json": {"frames": good["frames"]}}, 422, "camera"),
        ("width of the wrong type", "POST", {"json": {**good, "camera": {**good["camera"], "width": "wide"}}}, 422,
         "camera.width"),
        ("malformed JSON", "POST", {"content": b'{"frames": [', "headers": {"content-type": "application/json"}},
         400, "JSON"),
        ("wrong method", "GET", {}, 405, "Method Not Allowed"),
    ]
    for case, method, kwargs, status, words in cases:
        r = httpx.request(method, f"{service.url}/v1/pose", timeout=60, **kwargs)
        assert (r.status_code, words in r.text) == (status, True), f"{case}: {r.status_code} {r.text[:300]}"
        _good_pose(service.url, clip)


def test_stream_bad_openings_and_frames_get_their_message_and_the_next_session_works(service, clip):
    camera = clip.camera_json()
    no_k = json.dumps({"camera": {k: v for k, v in camera.items() if k != "K"}})
    for opening, reason in ((b"\x00binary", "opening: expected a JSON text message"),
                            ("not json at all", "opening: "), (no_k, "opening.camera.K")):
        with connect(stream_url(service.url), proxy=None) as ws:
            ws.send(opening)
            with pytest.raises(ConnectionClosed) as closed:
                ws.recv(timeout=30)
        assert closed.value.rcvd.code == 4400 and closed.value.rcvd.reason.startswith(reason), closed.value.rcvd
        with StreamClient(service.url, camera) as stream:
            assert stream.send(clip.frames[0])["type"] == "pose"
    with pytest.raises(StreamClosed) as refused:
        StreamClient(service.secure, camera, token="wrong")
    assert refused.value.code == 4401 and "bearer token" in refused.value.reason
    with StreamClient(service.url, camera) as stream:
        assert stream.send(b"not an image")["error"] == "frame: not a PNG or JPEG image"
        assert stream.send(clip.frames[0])["type"] == "pose"  # the same session goes on


def test_model_bad_requests_get_their_status_and_the_next_one_is_answered(service):
    cases = [  # (case, method, url, headers, status, words in the body)
        ("wrong method", "POST", f"{service.url}/v1/model", {}, 405, "Method Not Allowed"),
        ("no token", "GET", f"{service.secure}/v1/model", {}, 401, "authorization"),
        ("wrong token", "GET", f"{service.secure}/v1/model", {"Authorization": "Bearer wrong"}, 401, "authorization"),
        ("another scheme", "GET", f"{service.secure}/v1/model", {"Authorization": f"Basic {TOKEN}"}, 401,
         "authorization"),
    ]
    for case, method, url, headers, status, words in cases:
        r = httpx.request(method, url, headers=headers, timeout=30)
        assert (r.status_code, words in r.text) == (status, True), f"{case}: {r.status_code} {r.text[:300]}"
        for base, auth in ((service.url, {}), (service.secure, {"Authorization": f"Bearer {TOKEN}"})):
            info = httpx.get(f"{base}/v1/model", headers=auth, timeout=30)
            assert info.status_code == 200 and info.json()["clip_len"] == T
