"""Camera effects: exposure changes, hard frames (lens glare / flare, eclipse) and sensor noise.

Images here are float32 BGR in digital numbers (0..255 after exposure), modified in place where possible
because a 1280 x 720 x 3 frame costs a few milliseconds per pass.
"""

from __future__ import annotations

import cv2
import numpy as np

NORMAL, GLARE, ECLIPSE = "", "glare", "eclipse"
ECLIPSE_SUN = 0.02  # fraction of sunlight left in eclipse (the penumbra's last light): a very dark frame
NOISE_PAD = 32


def hard_schedule(rng: np.random.Generator, frames: int, rate: float, eclipse_share: float) -> list[str]:
    """Per-frame kind: `""`, `"glare"` or `"eclipse"`. About `rate * frames` hard frames (stochastic rounding
    keeps the expected rate exact), in short bursts of 1 to 5 frames as a real eclipse or glint lasts."""
    kinds = [NORMAL] * frames
    remaining = min(int(np.floor(rate * frames + rng.random())), frames)
    while remaining:
        kind = ECLIPSE if rng.random() < eclipse_share else GLARE
        start, length = int(rng.integers(0, frames)), int(rng.integers(1, 6))
        for i in range(start, start + length):
            if remaining and kinds[i % frames] == NORMAL:
                kinds[i % frames] = kind
                remaining -= 1
    return kinds


def exposure_curve(rng: np.random.Generator, frames: int, jitter: float) -> np.ndarray:
    """Per-frame exposure gains `(F,)`: a per-sequence level `exp(U(-j, j))`, a slow +-10 % drift, and up to
    two auto-exposure steps of `exp(N(0, j / 2))`."""
    s = np.linspace(0.0, 1.0, frames)
    gain = np.exp(rng.uniform(-jitter, jitter)) * (1 + 0.1 * np.sin(2 * np.pi * rng.uniform(0.3, 1.5) * s
                                                                   + rng.uniform(0, 2 * np.pi)))
    for _ in range(int(rng.integers(0, 3))):
        gain[int(rng.integers(0, frames)):] *= np.exp(rng.normal(0.0, jitter / 2))
    return gain


def add_glare(image: np.ndarray, rng: np.random.Generator) -> None:
    """Sun just outside or at the edge of the field: veiling glow, diffraction streaks and flare ghosts along
    the line through the image centre. `image (H, W, 3)` radiance, modified in place."""
    h, w = image.shape[:2]
    side = int(rng.integers(0, 4))
    along = rng.uniform(0.1, 0.9)
    out = rng.uniform(-0.05, 0.25) * min(w, h)  # > 0: beyond the edge
    sun = {0: (along * w, -out), 1: (w + out, along * h), 2: (along * w, h + out), 3: (-out, along * h)}[side]
    sun = np.array(sun)
    # Veiling glow, computed at 1/8 resolution: it is smooth.
    sw, sh = w // 8 + 1, h // 8 + 1
    yy, xx = np.mgrid[0:sh, 0:sw].astype(np.float32) * 8
    r2 = ((xx - sun[0]) ** 2 + (yy - sun[1]) ** 2) / (0.12 * w) ** 2
    glow = rng.uniform(1.0, 3.0) / (1.0 + r2) + rng.uniform(0.02, 0.08)
    glow = cv2.resize(glow.astype(np.float32), (w, h), interpolation=cv2.INTER_LINEAR)
    tint = np.array([0.95, 0.97, 1.0], np.float32)
    overlay = np.zeros((h, w, 3), np.float32)
    centre = np.array([w / 2, h / 2])
    for k in range(int(rng.integers(4, 8))):  # streaks from the aperture's blades
        ang = rng.uniform(0, np.pi) + k * np.pi / 4
        d = np.array([np.cos(ang), np.sin(ang)]) * 2 * max(w, h)
        p0, p1 = (sun - d).astype(int), (sun + d).astype(int)
        cv2.line(overlay, tuple(map(int, p0)), tuple(map(int, p1)), (0.25, 0.25, 0.25), int(rng.integers(2, 5)),
                 cv2.LINE_AA)
    for _ in range(int(rng.integers(3, 7))):  # ghosts: reflections between lens elements, mirrored through the centre
        p = centre + (centre - sun) * rng.uniform(-0.6, 1.2)
        colour = tuple(float(c) for c in rng.uniform(0.02, 0.12, 3))
        cv2.circle(overlay, (int(p[0]), int(p[1])), int(rng.uniform(0.015, 0.08) * w), colour, -1, cv2.LINE_AA)
    overlay = cv2.GaussianBlur(overlay, (0, 0), 3.0)
    image += glow[:, :, None] * tint
    image += overlay


class SensorNoise:
    """Shot + read noise, `sigma = read + shot * sqrt(signal)` in digital numbers, `signal` the pixel's
    luminance. One Gaussian field per sequence, sliced at a random offset and sign per frame: independent-
    looking noise at a fraction of the cost of drawing 2.7 M normals per frame. The noise is the same on the
    three channels (luminance noise), which also keeps it to one channel of arithmetic."""

    def __init__(self, rng: np.random.Generator, width: int, height: int, read: float, shot: float) -> None:
        self.field = rng.standard_normal((height + NOISE_PAD, width + NOISE_PAD), dtype=np.float32)
        self.read, self.shot = np.float32(read), np.float32(shot)

    def apply(self, image: np.ndarray, rng: np.random.Generator) -> None:
        """Add noise to `image (H, W, 3)` float32 DN in place."""
        h, w = image.shape[:2]
        ox, oy = rng.integers(0, NOISE_PAD, 2)
        sigma = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
        np.maximum(sigma, 0.0, out=sigma)
        np.sqrt(sigma, out=sigma)
        sigma *= self.shot * np.float32((-1.0, 1.0)[rng.integers(0, 2)])  # the draw `rng.choice` makes, cheaper
        sigma += self.read
        sigma *= self.field[oy:oy + h, ox:ox + w]
        cv2.add(image, cv2.cvtColor(sigma, cv2.COLOR_GRAY2BGR), dst=image)  # numpy's (H, W, 1) broadcast is slow
