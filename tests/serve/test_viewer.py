"""The `/ui` viewer in headless Chromium (the system's, driven by Playwright): it streams a picked folder of
frames through `WS /v1/stream` and draws what the server answered (keypoints, the projected 3D box, translation
and rotation plots)."""

from __future__ import annotations

import json
import shutil
from collections.abc import Iterator

import numpy as np
import pytest
from playwright.sync_api import Page, sync_playwright

from talon.geometry.box import box_corners
from talon.geometry.camera import project
from talon.geometry.rotations import quat_to_matrix
from talon.serve.client import StreamClient

from .serving import T

pytestmark = pytest.mark.integration
KEYPOINT_RGB = [0, 255, 102]  # the viewer's keypoint colour, #00ff66


@pytest.fixture
def page() -> Iterator[Page]:
    """A page of the system's headless Chromium (Playwright's own browser download is not used)."""
    exe = shutil.which("chromium")
    if exe is None:
        raise RuntimeError("the browser tests need headless Chromium: apt-get install chromium")
    with sync_playwright() as playwright:
        browser = playwright.chromium.launch(executable_path=exe, args=["--no-sandbox", "--disable-gpu"])
        try:
            yield browser.new_page()
        finally:
            browser.close()


def test_the_viewer_streams_a_folder_and_draws_the_servers_poses(service, clip, local, page, tmp_path):
    frames = tmp_path / "frames"
    frames.mkdir()
    for i, data in enumerate(clip.frames[: T + 4]):
        (frames / f"{i:03d}.jpg").write_bytes(data)
    camera = tmp_path / "camera.json"
    camera.write_text(json.dumps(clip.camera_json()))
    with StreamClient(service.url, clip.camera_json()) as stream:  # what the server answers these frames
        expected = [stream.send(p.read_bytes()) for p in sorted(frames.iterdir())]

    page.goto(f"{service.url}/ui")
    page.set_input_files("#files", sorted(frames.iterdir()))
    page.set_input_files("#camera", camera)
    page.click("#start")
    page.wait_for_function("window.talonViewer.done", timeout=180_000)
    state = page.evaluate("window.talonViewer")
    assert state["error"] is None, state["error"]
    assert [p["index"] for p in state["poses"]] == list(range(len(expected)))

    lo, hi = local.keypoints.points.min(0), local.keypoints.points.max(0)
    corners = box_corners(lo, hi)
    for got, want, drawn, t, angle in zip(state["poses"], expected, state["drawn"], state["plot"]["t"],
                                          state["plot"]["angle"], strict=True):
        np.testing.assert_allclose(np.array(got["keypoints"]), np.array(want["keypoints"]), atol=1e-3)
        np.testing.assert_allclose(np.array(drawn["keypoints"]), np.array(got["keypoints"])[:, :2], atol=1e-9)
        if got["pnp_ok"]:
            box = project(corners, quat_to_matrix(np.array(got["q"])), np.array(got["t"]), clip.camera)
            np.testing.assert_allclose(np.array(drawn["box"]), box, atol=1e-6)
            np.testing.assert_allclose(t, got["t"], atol=1e-12)
            assert angle == pytest.approx(np.degrees(2 * np.arccos(min(1.0, abs(got["q"][3])))), abs=1e-9)
    # The last frame is on the canvas with its keypoints drawn over it.
    inside = [(u, v) for u, v, _ in state["poses"][-1]["keypoints"]
              if 4 <= u < clip.camera.width - 4 and 4 <= v < clip.camera.height - 4]
    assert inside
    colours = page.evaluate(
        "points => points.map(([u, v]) => Array.from("
        "document.getElementById('frame').getContext('2d').getImageData(u, v, 1, 1).data.slice(0, 3)))",
        [[round(u), round(v)] for u, v in inside])
    hits = [c == KEYPOINT_RGB for c in colours]
    assert sum(hits) >= 0.8 * len(hits), colours
