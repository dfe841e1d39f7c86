"""One sequence, frame by frame: trajectory, sky, lighting, hard frames, exposure and noise -> 8-bit images
with their labels.

Randomness: sequence `i` of seed `s` draws from `SeedSequence(s, spawn_key=(0, i, part))`, one stream per
part (trajectory, sky, effects, and one per frame), so it does not depend on the worker that renders it, on
the other sequences, or on the order frames are rendered in. Seeds `s` and `s + 1` share no sequence.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from functools import cached_property, lru_cache

import cv2
import numpy as np

from talon.data.synthetic.backgrounds import Sky, draw_stars, earth_limb
from talon.data.synthetic.config import SynthConfig
from talon.data.synthetic.effects import (
    ECLIPSE,
    ECLIPSE_SUN,
    GLARE,
    SensorNoise,
    add_glare,
    exposure_curve,
    hard_schedule,
)
from talon.data.synthetic.materials import CrinkleTexture, crinkle_texture
from talon.data.synthetic.mesh import load_mesh_target
from talon.data.synthetic.random_craft import canonical_box, random_spacecraft
from talon.data.synthetic.render import Layer, keypoint_visibility, render
from talon.data.synthetic.shading import Lighting
from talon.data.synthetic.spacecraft import Spacecraft, build_spacecraft
from talon.data.synthetic.trajectory import make_trajectory
from talon.geometry.rotations import matrix_to_quat

SEQUENCE_STREAM, SPLIT_STREAM = 0, 1  # first spawn-key entry: per-sequence streams, the split permutation
TRAJECTORY, SKY, EFFECTS, FRAME, CRAFT = range(5)
SPACE_AMBIENT = np.array([0.012, 0.012, 0.012])
SUN = 1.8  # full-sun scale: a white surface facing the sun saturates at exposure 1, as in flight imagery
EARTHSHINE = np.array([0.09, 0.06, 0.04])  # BGR: bluish light reflected by the Earth
ECLIPSE_AMBIENT, ECLIPSE_EARTH = 0.3, 0.03  # in eclipse: the ambient light left, the Earth's night-side gain
PSF_SIGMA = 0.7  # pixels of the camera: the lens' point-spread function, a Gaussian


@lru_cache(maxsize=4)
def _target(target: str, mesh: str | None, keypoints: str | None, scale: float, num_keypoints: int) -> Spacecraft:
    return build_spacecraft(target) if mesh is None else load_mesh_target(mesh, scale, keypoints, num_keypoints)


@lru_cache(maxsize=1)
def _crinkle() -> CrinkleTexture:
    return crinkle_texture()


def assets(cfg: SynthConfig | None = None) -> tuple[Spacecraft, CrinkleTexture]:
    """The target of `cfg` (the mesh `cfg.mesh`, else the embedded `cfg.target`; without `cfg`, the default
    target) and the foil texture, each built or read once per process (a mesh file by its path)."""
    cfg = cfg or SynthConfig()
    return _target(cfg.target, cfg.mesh, cfg.keypoints, cfg.scale, cfg.num_keypoints), _crinkle()


def keypoint_craft(cfg: SynthConfig) -> Spacecraft:
    """The spacecraft whose keypoint model and mesh a dataset is written with: the target, or the canonical
    box every random craft fills."""
    return canonical_box() if cfg.craft == "random" else assets(cfg)[0]


def stream(cfg: SynthConfig, index: int, *key: int) -> np.random.Generator:
    """The random stream of one part of sequence `index`."""
    return np.random.default_rng(np.random.SeedSequence(cfg.seed, spawn_key=(SEQUENCE_STREAM, index, *key)))


@dataclass(frozen=True)
class Frame:
    """A rendered frame: `image (H, W, 3) uint8` BGR, pose `R (3, 3)`, `t (3,)`, `q (4,)` xyzw (w >= 0),
    `visibility (K,)` bool, `hard` kind (`""`, `"glare"`, `"eclipse"`) and the spacecraft's `layer`."""

    index: int
    image: np.ndarray
    R: np.ndarray
    t: np.ndarray
    q: np.ndarray
    visibility: np.ndarray
    hard: str
    layer: Layer


class SequenceRenderer:
    """Draws everything about sequence `index` that is fixed over its frames; `frame(i)` renders frame `i`."""

    def __init__(self, cfg: SynthConfig, index: int) -> None:
        self.cfg, self.index = cfg, index
        self.craft, self.crinkle = assets(cfg)
        # Box corners of a random craft are virtual points: visible when in the image, never occluded.
        self.occlusion_tolerance = cfg.visibility_tolerance * self.craft.diameter
        if cfg.craft == "random":
            self.craft, self.occlusion_tolerance = random_spacecraft(stream(cfg, index, CRAFT), cfg.frame_cues), np.inf
        self.camera = cfg.camera
        self.trajectory = make_trajectory(stream(cfg, index, TRAJECTORY), cfg, self.craft.diameter)
        # The stars are points of the camera's frame; the Earth is drawn on a canvas at `earth_scale` times the
        # camera's resolution (1: the frame's own), the same Earth from the same stream at any scale.
        scale = self.earth_scale()
        self.canvas_size = (max(1, round(cfg.width * scale)), max(1, round(cfg.height * scale)))
        w, h = self.canvas_size
        rng = stream(cfg, index, SKY)
        self.stars = draw_stars(rng, cfg.width, cfg.height, cfg.star_density)
        self.has_earth = bool(rng.random() < cfg.earth_rate)
        self.earth, self.earth_origin = earth_limb(rng, w, h, self.trajectory.sky_shift * (w / cfg.width)) \
            if self.has_earth else (None, (0, 0))
        self.ambient = EARTHSHINE * rng.uniform(0.5, 1.0) if self.has_earth else SPACE_AMBIENT
        rng = stream(cfg, index, EFFECTS)
        self.hard = hard_schedule(rng, cfg.frames, cfg.hard_rate, cfg.eclipse_share)
        self.exposure = exposure_curve(rng, cfg.frames, cfg.exposure_jitter)
        self.noise = self.sensor_noise(rng)

    def earth_scale(self) -> float:
        """The Earth canvas' resolution over the camera's (1: the frame's own). A subclass that renders other
        pixels (`talon.data.synthetic.crop_render`) overrides it; `self.craft` and `self.trajectory` are set."""
        return 1.0

    @cached_property
    def sky(self) -> Sky:
        """The frame's far background: the star field and the Earth canvas, made on first use."""
        return Sky(stars=self.stars.canvas(), earth=self.earth, earth_origin=self.earth_origin)

    def sensor_noise(self, rng: np.random.Generator) -> SensorNoise:
        """The sequence's sensor noise, the last draw of its effects stream `rng`: over the whole frame."""
        cfg = self.cfg
        return SensorNoise(rng, cfg.width, cfg.height, cfg.read_noise, cfg.shot_noise)

    def lighting(self, i: int) -> Lighting:
        """The sun and ambient light of frame `i` (dimmed in eclipse)."""
        eclipse = self.hard[i] == ECLIPSE
        return Lighting(sun=self.trajectory.sun[i], intensity=SUN * (ECLIPSE_SUN if eclipse else 1.0),
                        ambient=self.ambient * (ECLIPSE_AMBIENT if eclipse else 1.0))

    def earth_gain(self, i: int) -> float:
        """The Earth's brightness in frame `i`: in eclipse the Earth below is on its night side too; stars stay."""
        return ECLIPSE_EARTH if self.hard[i] == ECLIPSE else 1.0

    def frame(self, i: int) -> Frame:
        cfg, traj, kind = self.cfg, self.trajectory, self.hard[i]
        rng = stream(cfg, self.index, FRAME, i)
        R, t = traj.R[i], traj.t[i]
        layer = render(self.craft, self.crinkle, R, t, self.camera, self.lighting(i))
        image = self.sky.frame(traj.sky_shift[i], cfg.width, cfg.height, earth_gain=self.earth_gain(i))
        h, w = layer.mask.shape
        if layer.mask.any():
            np.copyto(image[layer.y0:layer.y0 + h, layer.x0:layer.x0 + w], layer.radiance,
                      where=layer.mask[:, :, None])
            # Optics blur the spacecraft's edges (and sub-pixel parts) like a real lens' point-spread function.
            y0, y1 = max(layer.y0 - 2, 0), min(layer.y0 + h + 2, cfg.height)
            x0, x1 = max(layer.x0 - 2, 0), min(layer.x0 + w + 2, cfg.width)
            image[y0:y1, x0:x1] = cv2.GaussianBlur(image[y0:y1, x0:x1], (3, 3), PSF_SIGMA)
        if kind == GLARE:
            add_glare(image, rng)
        image *= np.float32(255.0 * self.exposure[i])
        self.noise.apply(image, rng)
        np.maximum(image, 0.0, out=image)  # convertScaleAbs below would mirror negatives; it rounds and saturates
        visibility = keypoint_visibility(layer, self.craft.keypoints, R, t, self.camera, self.occlusion_tolerance)
        return Frame(index=i, image=cv2.convertScaleAbs(image), R=R, t=t, q=matrix_to_quat(R), visibility=visibility,
                     hard=kind, layer=layer)

    def __iter__(self) -> Iterator[Frame]:
        return (self.frame(i) for i in range(self.cfg.frames))

    def summary(self) -> dict:
        """JSON-ready facts for the dataset card."""
        ranges = np.linalg.norm(self.trajectory.t, axis=1)
        return {"profile": self.trajectory.profile, "background": "earth" if self.has_earth else "stars",
                "range_m": [float(ranges.min()), float(ranges.max())],
                "hard_frames": {str(i): k for i, k in enumerate(self.hard) if k}}
