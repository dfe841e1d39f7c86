"""The pose service over real HTTP on the session's Ray: results equal the in-process path, API metadata, bad
input gives a 4xx naming the field while the replica keeps serving, auth, multipart, clip lengths, load.

Two applications serve one untrained tiny model whose keypoints depend on the image (`sharp_checkpoint`): `/`
without auth from `models:/talon@champion` on the MLflow server, `/secure` with `TALON_API_TOKEN` set from the
checkpoint folder."""

from __future__ import annotations

import base64
import io
import json
import os
import re
import signal
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import httpx
import numpy as np
import pytest
from PIL import Image

from talon.cluster.head import free_port
from talon.geometry.camera import Camera
from talon.geometry.pnp import solve_pnp
from talon.inference import PoseEstimator
from talon.model.pose import FramePose
from talon.serve import pose_app
from talon.serve.options import ServeOptions
from talon.serve.requests import decode_image

from .serving import MAX_FRAMES, MAX_PAYLOAD_MB, TOKEN, Clip, T, png

pytestmark = pytest.mark.integration


@pytest.fixture(scope="module")
def onnx_url(service, trained, tiny_dataset, tmp_path_factory) -> str:
    """`talon export` of `models:/talon@champion` (logged under its training run on the MLflow server), served
    with `backend='onnx'` from that registry URI at `/onnx`."""
    from ray import serve

    from talon.cli.main import main as talon_main

    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("MLFLOW_TRACKING_URI", trained.tracking_uri)
        assert talon_main(["export", "--model", "models:/talon@champion", "--data", str(tiny_dataset), "--split",
                           "train", "--sequences", "1", "--out", str(tmp_path_factory.mktemp("onnx") / "export"),
                           "--workdir", str(tmp_path_factory.mktemp("export-work"))]) == 0
    options = ServeOptions(model="models:/talon@champion", backend="onnx", tracking_uri=trained.tracking_uri,
                           cache_dir=str(tmp_path_factory.mktemp("onnx-cache")), max_frames=MAX_FRAMES,
                           max_batch_clips=8, cpus_per_replica=1)
    serve.run(pose_app(options, runtime_env={"env_vars": {"TALON_API_TOKEN": ""}}), name="onnx", route_prefix="/onnx")
    return f"{service.url}/onnx"


def recover_poses_px(frames: list[dict], camera: Camera, points: np.ndarray) -> list[FramePose]:
    """The poses PnP gives from each served frame's own keypoints (original pixels)."""
    out = []
    for frame in frames:
        uv = np.array(frame["keypoints"])  # (K, 3): u, v, confidence
        result = solve_pnp(points, uv[:, :2], camera)
        out.append(FramePose(q=result.q, t=result.t, keypoints_px=uv[:, :2], confidence=uv[:, 2],
                             used=result.inliers, reprojection_error_px=result.reprojection_error_px, ok=result.ok))
    return out


def _in_process(local: PoseEstimator, clip: Clip, frames: slice, boxes: bool) -> list:
    images = [decode_image(f, "frame", clip.camera) for f in clip.frames[frames]]
    return local.estimate_sync(images, clip.camera, clip.boxes[frames] if boxes else None).poses


def _assert_same_poses(frames: list[dict], poses: list, atol_px: float = 1e-3) -> None:
    assert len(frames) == len(poses)
    for got, want in zip(frames, poses, strict=True):
        assert got["pnp_ok"] == want.ok
        kp = np.array(got["keypoints"])
        np.testing.assert_allclose(kp[:, :2], want.keypoints_px, atol=atol_px)
        np.testing.assert_allclose(kp[:, 2], want.confidence, atol=1e-4)
        if want.ok:
            np.testing.assert_allclose(got["q"], want.q, atol=1e-4)
            np.testing.assert_allclose(got["t"], want.t, rtol=1e-4, atol=1e-6)
            assert got["reprojection_error_px"] == pytest.approx(want.reprojection_error_px, rel=1e-3, abs=1e-3)
            assert np.linalg.norm(got["q"]) == pytest.approx(1.0) and got["q"][3] >= 0


@pytest.mark.parametrize("boxes", [True, False], ids=["boxes", "two-pass"])
def test_poses_over_http_equal_the_in_process_path(service, clip, local, trained, boxes):
    r = httpx.post(f"{service.url}/v1/pose", json=clip.payload(boxes=boxes, frames=slice(0, T)), timeout=60)
    assert r.status_code == 200, r.text
    body = r.json()
    assert body["model"] == {"name": "talon", "version": trained.version, "uri": "models:/talon@champion"}
    assert {"decode", "crop", "model", "pnp"} <= set(body["timings_ms"])
    _assert_same_poses(body["frames"], _in_process(local, clip, slice(0, T), boxes))


def test_the_onnx_backend_answers_with_the_torch_poses(onnx_url, clip, local_fp32):
    info = httpx.get(f"{onnx_url}/v1/model", timeout=30).json()
    assert info["backend"] == "onnx" and info["precision"] == "fp32" and info["clip_len"] == T
    r = httpx.post(f"{onnx_url}/v1/pose", json=clip.payload(boxes=False, frames=slice(0, T + 3)), timeout=60)
    assert r.status_code == 200, r.text
    # An untrained model's keypoints fit no pose (residuals of tens of pixels), and there PnP turns onnxruntime's
    # 1e-5 px differences from torch into percents of the pose. So the keypoints must be torch's within 1e-3 px,
    # and the poses those that PnP gives from the served keypoints themselves.
    # A confidence is the mass within a disc about the keypoint (`talon.model.dsnt.mass_near`): a heatmap pixel
    # whose centre lies within float error of the disc's edge may fall on either side, so the two may differ by
    # that pixel's probability. The tolerance is 1.5 times a uniform map's pixel, 1 / (Hw Ww): an edge pixel of a
    # map no lighter than uniform there, as this model's maps are away from their peaks.
    frames = r.json()["frames"]
    torch_poses = _in_process(local_fp32, clip, slice(0, T + 3), boxes=False)
    heatmap_side = local_fp32.cfg.data.image_size // local_fp32.cfg.model.backbone.patch_size * 8  # 3 2x ups
    for got, want in zip(frames, torch_poses, strict=True):
        np.testing.assert_allclose(np.array(got["keypoints"])[:, :2], want.keypoints_px, atol=1e-3)
        np.testing.assert_allclose(np.array(got["keypoints"])[:, 2], want.confidence,
                                   atol=1e-4 + 1.5 / heatmap_side**2)
        assert got["pnp_ok"] == want.ok
    _assert_same_poses(frames, recover_poses_px(frames, clip.camera, local_fp32.keypoints.points))


@pytest.mark.parametrize("n", [1, T - 1, T + 3, MAX_FRAMES])
def test_fewer_and_more_frames_than_the_clip_length(service, clip, local, n):
    r = httpx.post(f"{service.url}/v1/pose", json=clip.payload(frames=slice(0, n)), timeout=60)
    assert r.status_code == 200, r.text
    _assert_same_poses(r.json()["frames"], _in_process(local, clip, slice(0, n), boxes=True))


def test_multipart_like_curl_gives_the_json_result(service, clip):
    files = [("frames", (f"{i}.png", png(f), "image/png")) for i, f in enumerate(clip.frames[:T])]
    files.append(("camera", ("camera.json", json.dumps(clip.camera_json()), "application/json")))
    r = httpx.post(f"{service.url}/v1/pose", files=files, data={"boxes": json.dumps(clip.boxes[:T].tolist())},
                   timeout=60)
    assert r.status_code == 200, r.text
    as_json = httpx.post(f"{service.url}/v1/pose", json=clip.payload(frames=slice(0, T)), timeout=60).json()
    # PNG is lossless: the same pixels as the JPEG frames decoded, so the same poses.
    for a, b in zip(r.json()["frames"], as_json["frames"], strict=True):
        np.testing.assert_allclose(a["keypoints"], b["keypoints"], atol=1e-3)
        assert a["pnp_ok"] == b["pnp_ok"]


def test_the_docs_page_renders_offline_in_a_browser(service, rendered):
    """Swagger UI draws the routes from its own JS and CSS, served by the replica: no CDN is reachable here."""
    dom = rendered(f"{service.url}/docs")
    assert "/v1/pose" in dom and "/v1/model" in dom and "/healthz" in dom


def test_model_metadata_health_and_docs(service, trained):
    info = httpx.get(f"{service.url}/v1/model", timeout=30).json()
    assert info["clip_len"] == T and info["input_size"] == 128 and info["backbone"] == "standin"
    assert info["model"]["version"] == trained.version and info["max_frames"] == MAX_FRAMES
    assert len(info["keypoints"]["names"]) == len(info["keypoints"]["points_3d"]) >= 4
    assert info["crop_without_boxes"] == "two-pass" and info["backend"] == "torch"
    health = httpx.get(f"{service.url}/healthz", timeout=30)
    assert health.status_code == 200 and health.json()["status"] == "ok"
    for base, prefix in ((service.url, ""), (service.secure, "/secure")):  # /docs works offline: no CDN
        docs = httpx.get(f"{base}/docs", timeout=30)
        assets = re.findall(r'(?:src|href)="([^"]+\.(?:js|css))"', docs.text)
        assert docs.status_code == 200 and len(assets) == 2, docs.text
        assert all(a.startswith(f"{prefix}/static-offline-docs/") for a in assets), assets
        for asset in assets:
            got = httpx.get(f"{service.url.rstrip('/')}{asset}", timeout=30)
            assert got.status_code == 200 and len(got.content) > 10_000, asset
    spec = httpx.get(f"{service.url}/openapi.json", timeout=30).json()
    body = spec["paths"]["/v1/pose"]["post"]["requestBody"]["content"]
    assert {"application/json", "multipart/form-data"} <= set(body)
    assert {"frames", "camera", "boxes"} <= set(spec["components"]["schemas"]["PoseRequest"]["properties"])
    assert spec["components"]["securitySchemes"] == {"HTTPBearer": {
        "type": "http", "scheme": "bearer", "description": "the replica's TALON_API_TOKEN, when it has one"}}
    assert spec["paths"]["/v1/pose"]["post"]["security"] == [{"HTTPBearer": []}]
    assert "security" not in spec["paths"]["/healthz"]["get"]


def _jpeg_truncated(jpeg: bytes) -> bytes:
    return jpeg[: len(jpeg) // 2]


def _bmp(jpeg: bytes) -> bytes:
    out = io.BytesIO()
    Image.open(io.BytesIO(jpeg)).save(out, format="BMP")
    return out.getvalue()


def _with(payload: dict, path: tuple, value: object) -> dict:
    body = json.loads(json.dumps(payload))
    target = body
    for key in path[:-1]:
        target = target[key]
    target[path[-1]] = value
    return body


def _b64(data: bytes) -> str:
    return base64.b64encode(data).decode()


def _bad_requests(clip: Clip) -> list[tuple[str, dict, int, str, str]]:
    """(case, httpx kwargs, status, field, words in the message)."""
    good = clip.payload(frames=slice(0, 2))
    k_nan = json.dumps(good).replace(json.dumps(good["camera"]["K"][0][0]), "NaN", 1)
    k_inf = json.dumps(good).replace(json.dumps(good["camera"]["K"][0][0]), "1e999", 1)
    return [
        ("not an image", {"json": _with(good, ("frames", 0), _b64(b"hello, not an image"))}, 400, "frames[0]",
         "not a PNG or JPEG"),
        ("truncated JPEG", {"json": _with(good, ("frames", 1), _b64(_jpeg_truncated(clip.frames[1])))}, 400,
         "frames[1]", "cannot decode"),
        ("truncated PNG", {"json": _with(good, ("frames", 0), _b64(png(clip.frames[0])[:3000]))}, 400, "frames[0]",
         "cannot decode"),
        ("BMP", {"json": _with(good, ("frames", 0), _b64(_bmp(clip.frames[0])))}, 400, "frames[0]", "BMP"),
        ("not base64", {"json": _with(good, ("frames", 0), "%%%")}, 400, "frames[0]", "base64"),
        ("size vs camera", {"json": _with(good, ("camera", "width"), 640)}, 422, "frames[0]",
         "camera says 640x180"),
        ("NaN in K", {"content": k_nan, "headers": {"content-type": "application/json"}}, 422, "camera",
         "NaN or inf"),
        ("inf in K", {"content": k_inf, "headers": {"content-type": "application/json"}}, 422, "camera",
         "NaN or inf"),
        ("singular K", {"json": _with(good, ("camera", "K"), [[300, 0, 160], [600, 0, 320], [0, 0, 1]])}, 422,
         "camera", "singular"),
        ("K not 3x3", {"json": _with(good, ("camera", "K"), [[300, 0, 160], [0, 300, 90]])}, 422, "camera.K",
         "3 items"),
        ("ragged K", {"json": _with(good, ("camera", "K"), [[300, 0, 160], [0, 300], [0, 0, 1]])}, 422,
         "camera.K[1]", "3 items"),
        ("six distortion coefficients", {"json": _with(good, ("camera", "dist"), [0.0] * 6)}, 422, "camera.dist",
         "at most 5"),
        ("too many frames", {"json": clip.payload(frames=slice(0, 1)) | {
            "frames": [_b64(clip.frames[0])] * (MAX_FRAMES + 1), "boxes": None}}, 422, "frames",
         f"at most {MAX_FRAMES}"),
        ("payload over the limit", {"json": _with(good, ("frames", 0), "A" * int(MAX_PAYLOAD_MB * 1e6))}, 413, "body",
         "limit"),
        ("frames not a list", {"json": _with(good, ("frames",), "abc")}, 422, "frames", "valid array"),
        ("width not an integer", {"json": _with(good, ("camera", "width"), "wide")}, 422, "camera.width",
         "integer"),
        ("K entry a string", {"json": _with(good, ("camera", "K", 0, 0), "f")}, 422, "camera.K[0][0]", "number"),
        ("box of 3 numbers", {"json": _with(good, ("boxes", 0), [1, 2, 3])}, 422, "boxes[0]", "4"),
        ("box count", {"json": _with(good, ("boxes",), good["boxes"][:1])}, 422, "boxes", "1 boxes for 2 frames"),
        ("inverted box", {"json": _with(good, ("boxes", 0), [50, 50, 10, 10])}, 422, "boxes[0]", "x0 < x1"),
        ("missing camera", {"json": {"frames": good["frames"]}}, 422, "camera", "required"),
        ("unknown field", {"json": good | {"box": []}}, 422, "box", "not permitted"),
        ("malformed JSON", {"content": b'{"frames": [', "headers": {"content-type": "application/json"}}, 400,
         "body", "JSON"),
        ("multipart without camera", {"files": [("frames", ("a.jpg", clip.frames[0], "image/jpeg"))]}, 422,
         "camera", "missing"),
        ("multipart camera types", {"files": [("frames", ("a.jpg", clip.frames[0], "image/jpeg"))],
                                    "data": {"camera": json.dumps(good["camera"] | {"height": -1})}}, 422,
         "camera.height", "greater than 0"),
        ("plain text", {"content": b"hello", "headers": {"content-type": "text/plain"}}, 415, "content-type",
         "application/json"),
    ]


def test_bad_input_gets_a_4xx_naming_the_field_and_the_replica_keeps_serving(service, clip, local):
    replica_before = httpx.get(f"{service.url}/healthz", timeout=30).json()
    failures = []
    for case, kwargs, status, field, words in _bad_requests(clip):
        r = httpx.post(f"{service.url}/v1/pose", timeout=60, **kwargs)
        detail = r.json().get("detail", []) if r.headers.get("content-type") == "application/json" else []
        fields = [d.get("field") for d in detail]
        messages = " ".join(d.get("message", "") for d in detail)
        if r.status_code != status or field not in fields or words.lower() not in messages.lower():
            failures.append(f"{case}: {r.status_code} {r.text[:300]}")
    assert not failures, "\n".join(failures)
    r = httpx.post(f"{service.url}/v1/pose", json=clip.payload(frames=slice(0, T)), timeout=60)
    assert r.status_code == 200
    _assert_same_poses(r.json()["frames"], _in_process(local, clip, slice(0, T), boxes=True))
    replica_after = httpx.get(f"{service.url}/healthz", timeout=30).json()
    assert {k: replica_after[k] for k in ("status", "replica", "model")} == {
        k: replica_before[k] for k in ("status", "replica", "model")}  # the same replica, still serving
    assert replica_after["model_calls"]["served"] > replica_before["model_calls"]["served"]  # through its one thread


def test_auth_on_and_off(service, clip):
    body = clip.payload(frames=slice(0, 2))
    assert httpx.post(f"{service.url}/v1/pose", json=body, timeout=60).status_code == 200  # no token configured
    for headers in ({}, {"Authorization": "Bearer wrong"}, {"Authorization": TOKEN}):
        for method, path in (("POST", "/v1/pose"), ("GET", "/v1/model")):
            r = httpx.request(method, f"{service.secure}{path}", json=body if method == "POST" else None,
                              headers=headers, timeout=60)
            assert r.status_code == 401 and r.headers["www-authenticate"] == "Bearer", (headers, path, r.text)
            assert r.json()["detail"][0]["field"] == "authorization"
    auth = {"Authorization": f"Bearer {TOKEN}"}
    r = httpx.post(f"{service.secure}/v1/pose", json=body, headers=auth, timeout=60)
    assert r.status_code == 200 and r.json()["model"]["version"] is None and len(r.json()["frames"]) == 2
    assert httpx.get(f"{service.secure}/v1/model", headers=auth, timeout=30).status_code == 200
    assert httpx.get(f"{service.secure}/healthz", timeout=30).status_code == 200  # health stays open


def test_concurrent_load_from_eight_clients_has_no_errors_and_no_mixups(service, clip):
    """50 requests from 8 clients, two different clips alternating: every answer is 200 and is the answer to
    its own clip (batching across requests must not mix them up)."""
    clips = [clip.payload(frames=slice(0, T)), clip.payload(frames=slice(T, T + 3))]
    expected = [httpx.post(f"{service.url}/v1/pose", json=c, timeout=60).json()["frames"] for c in clips]

    def client(worker: int) -> list[tuple[int, int, list]]:
        out = []
        with httpx.Client(timeout=120) as http:
            for i in range(worker, 50, 8):
                r = http.post(f"{service.url}/v1/pose", json=clips[i % 2])
                out.append((i % 2, r.status_code, r.json()["frames"] if r.status_code == 200 else r.text))
        return out

    start = time.monotonic()
    with ThreadPoolExecutor(8) as pool:
        results = [row for rows in pool.map(client, range(8)) for row in rows]
    assert len(results) == 50 and time.monotonic() - start < 300
    assert [status for _, status, _ in results] == [200] * 50, [r for r in results if r[1] != 200][:2]
    for which, _, frames in results:
        assert len(frames) == len(expected[which])
        for got, want in zip(frames, expected[which], strict=True):
            np.testing.assert_allclose(got["keypoints"], want["keypoints"], atol=0.05)


def test_talon_serve_stops_cleanly_on_sigterm(trained, tmp_path):
    """A real SIGTERM (what Kubernetes sends) to `talon serve`: Serve shuts down, one line says so, exit 0 within
    15 s, and no native stack dump from Ray's own handler."""
    port = free_port()
    env = {**os.environ, "RAY_ADDRESS": "", "TALON_API_TOKEN": ""}
    proc = subprocess.Popen([str(Path(sys.executable).parent / "talon"), "serve", "--model", str(trained.checkpoint),
                             "--port", str(port)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env=env, cwd=tmp_path)
    try:
        deadline = time.monotonic() + 300
        while time.monotonic() < deadline and proc.poll() is None:
            try:
                if httpx.get(f"http://127.0.0.1:{port}/healthz", timeout=5).status_code == 200:
                    break
            except httpx.HTTPError:
                time.sleep(2)
        assert proc.poll() is None, proc.communicate()
        assert time.monotonic() < deadline, "talon serve never answered /healthz"
        proc.send_signal(signal.SIGTERM)
        out, err = proc.communicate(timeout=15)
    finally:
        proc.kill()
    assert proc.returncode == 0, err[-3000:]
    assert "talon serve: stopped (SIGTERM); Serve shut down" in out
    assert "SIGTERM received" not in err and "Traceback" not in err
