"""Decoding a request's frames: threads give the frames one thread gives, and a bad frame is named as alone."""

from __future__ import annotations

import io

import numpy as np
import pytest
from PIL import Image

from talon.geometry.camera import Camera
from talon.serve.requests import RequestError, decode_frames

CAMERA = Camera(K=np.array([[50.0, 0.0, 32.0], [0.0, 50.0, 24.0], [0.0, 0.0, 1.0]]), width=64, height=48)


def _png(seed: int) -> tuple[bytes, np.ndarray]:
    pixels = np.random.default_rng(seed).integers(0, 256, (48, 64, 3), dtype=np.uint8)
    out = io.BytesIO()
    Image.fromarray(pixels).save(out, format="PNG")  # lossless: the decoded frame is these pixels
    return out.getvalue(), pixels


def test_threaded_decoding_gives_each_frame_in_order():
    frames, pixels = zip(*(_png(seed) for seed in range(6)), strict=True)
    for threads in (1, 3):
        for got, want in zip(decode_frames(list(frames), CAMERA, threads), pixels, strict=True):
            np.testing.assert_array_equal(got, want)


@pytest.mark.parametrize("threads", [1, 4])
def test_the_first_bad_frame_is_named(threads):
    good = _png(0)[0]
    frames = [good, b"not an image", good, b"\x89PNG\r\n\x1a\n truncated"]
    with pytest.raises(RequestError) as err:
        decode_frames(frames, CAMERA, threads)
    assert err.value.problems[0] == ("frames[1]", "not a PNG or JPEG image")
