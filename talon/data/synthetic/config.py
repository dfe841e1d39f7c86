"""`SynthConfig`: every parameter of the synthetic generator, validated once, written into the dataset card."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from talon.geometry.camera import SPADES_K, Camera

FORMATS = ("spark", "spades", "bop")
PROFILES = ("approach", "retreat", "fly_around")
CRAFTS = ("target", "random")  # the default spacecraft, or a new random craft per sequence (pretraining)
SPADES_WIDTH = 1280


@dataclass(frozen=True)
class SynthConfig:
    """Generator parameters. Ranges are in spacecraft diameters; angles in degrees; rates per second.

    The default camera is SPADES' (1280 x 720, f = 1258.6 px, principal point at `(W/2, H/2)`, no distortion);
    `focal=None` keeps SPADES' field of view at other sizes (`f = 1258.6 W / 1280`).
    Ranges of 2 to 10 diameters keep the whole spacecraft (its diameter spans `f / r` pixels, 629 px at 2 D)
    mostly inside a 1280 x 720 frame while spanning near (< 4 D), medium (4-7 D) and far (> 7 D).
    `craft='random'` draws a new spacecraft per sequence, labelled with the canonical box's corners
    (`talon.data.synthetic.random_craft`): pretraining data that holds no keypoint label of the target.
    """

    format: str = "spades"
    craft: str = "target"
    sequences: int = 20
    frames: int = 100
    seed: int = 0
    width: int = 1280
    height: int = 720
    focal: float | None = None
    fps: float = 10.0
    range_min: float = 2.0
    range_max: float = 10.0
    profiles: tuple[str, ...] = PROFILES
    fly_around_deg: tuple[float, float] = (20.0, 60.0)
    tumble_rate_deg_s: tuple[float, float] = (2.0, 12.0)
    nutation_deg: tuple[float, float] = (5.0, 40.0)
    sun_phase_deg: tuple[float, float] = (5.0, 95.0)
    drift: float = 0.15
    earth_rate: float = 0.35
    star_density: float = 500.0
    hard_rate: float = 0.1
    eclipse_share: float = 0.5
    exposure_jitter: float = 0.35
    read_noise: float = 2.0
    shot_noise: float = 0.5
    jpeg_quality: int = 95
    visibility_tolerance: float = 0.03
    split_fractions: tuple[float, float, float] = (0.7, 0.15, 0.15)

    def __post_init__(self) -> None:
        # Lists from JSON / YAML become tuples, so the config stays hashable and compares equal after a round trip.
        for name in ("profiles", "fly_around_deg", "tumble_rate_deg_s", "nutation_deg", "sun_phase_deg",
                     "split_fractions"):
            object.__setattr__(self, name, tuple(getattr(self, name)))
        if self.format not in FORMATS:
            raise ValueError(f"format: {self.format!r} is not one of {FORMATS}")
        if self.craft not in CRAFTS:
            raise ValueError(f"craft: {self.craft!r} is not one of {CRAFTS}")
        for name in ("sequences", "frames", "width", "height", "jpeg_quality"):
            value = getattr(self, name)
            if not isinstance(value, int | np.integer) or isinstance(value, bool) or value <= 0:
                raise ValueError(f"{name}: must be a positive integer, got {value!r}")
        if not isinstance(self.seed, int | np.integer) or self.seed < 0:
            raise ValueError(f"seed: must be a non-negative integer, got {self.seed!r}")
        if self.focal is not None and not (np.isfinite(self.focal) and self.focal > 0):
            raise ValueError(f"focal: must be positive and finite (or None), got {self.focal!r}")
        for name in ("fps", "range_min", "range_max", "star_density"):
            if not np.isfinite(getattr(self, name)) or getattr(self, name) <= 0:
                raise ValueError(f"{name}: must be positive and finite, got {getattr(self, name)!r}")
        if self.range_min >= self.range_max:
            raise ValueError(f"range_min: must be below range_max, got {self.range_min} >= {self.range_max}")
        if self.jpeg_quality > 100:
            raise ValueError(f"jpeg_quality: must be in 1..100, got {self.jpeg_quality}")
        if not self.profiles or any(p not in PROFILES for p in self.profiles):
            raise ValueError(f"profiles: must be a non-empty subset of {PROFILES}, got {self.profiles}")
        for name in ("drift", "earth_rate", "hard_rate", "eclipse_share", "exposure_jitter", "read_noise",
                     "shot_noise", "visibility_tolerance"):
            value = getattr(self, name)
            upper = 1.0 if name in ("drift", "earth_rate", "hard_rate", "eclipse_share") else np.inf
            if not 0.0 <= value <= upper:
                raise ValueError(f"{name}: must be in [0, {upper}], got {value!r}")
        for name in ("fly_around_deg", "tumble_rate_deg_s", "nutation_deg", "sun_phase_deg"):
            lo_hi = getattr(self, name)
            if len(lo_hi) != 2 or not 0.0 <= lo_hi[0] <= lo_hi[1]:
                raise ValueError(f"{name}: must be (low, high) with 0 <= low <= high, got {lo_hi}")
        fr = self.split_fractions
        if len(fr) != 3 or min(fr) < 0 or not np.isclose(sum(fr), 1.0):
            raise ValueError(f"split_fractions: must be three non-negative fractions summing to 1, got {fr}")

    @property
    def focal_px(self) -> float:
        """The focal length in pixels: `focal`, or SPADES' field of view at this width."""
        return float(self.focal) if self.focal is not None else float(SPADES_K[0, 0]) * self.width / SPADES_WIDTH

    @property
    def camera(self) -> Camera:
        """The pinhole camera of every frame: `focal_px`, principal point at the image centre, no distortion."""
        f = self.focal_px
        K = np.array([[f, 0.0, self.width / 2.0], [0.0, f, self.height / 2.0], [0.0, 0.0, 1.0]])
        return Camera(K=K, width=self.width, height=self.height)

    def to_dict(self) -> dict:
        """Plain JSON-ready values (tuples become lists)."""
        return {k: list(v) if isinstance(v, tuple) else v for k, v in dataclasses.asdict(self).items()}

    def replace(self, **changes: object) -> SynthConfig:
        """A copy with some fields changed; unknown names raise ValueError naming them."""
        unknown = sorted(set(changes) - {f.name for f in dataclasses.fields(self)})
        if unknown:
            raise ValueError(f"unknown generator parameter(s) {unknown}")
        return dataclasses.replace(self, **changes)
