"""`SynthConfig`: every parameter of the synthetic generator, validated once, written into the dataset card."""

from __future__ import annotations

from typing import Annotated, Any, Literal

import numpy as np
from pydantic import Field, model_validator

from talon.cli.errors import InputError
from talon.config.schema import DENSE_KINDS
from talon.config.settings import Count, NonNegative, Positive, Settings, Share, validated
from talon.data.synthetic.spacecraft import DEFAULT_TARGET, TARGETS
from talon.geometry.camera import SPADES_K, Camera

FORMATS = ("spark", "spades", "bop")
PROFILES = ("approach", "retreat", "fly_around")
CRAFTS = ("target", "random")  # the target (embedded or a mesh), or a new random craft per sequence (pretraining)
TARGET_NAMES = tuple(TARGETS)
MESH_KEYPOINTS = 11  # keypoints sampled on a mesh without a keypoint file (SPEED's Tango model has 11)
SPADES_WIDTH = 1280

Interval = tuple[NonNegative, NonNegative]  # (low, high) with low <= high, checked below


class SynthConfig(Settings):
    """Generator parameters. Ranges are in spacecraft diameters; angles in degrees; rates per second.

    The default camera is SPADES' (1280 x 720, f = 1258.6 px, principal point at `(W/2, H/2)`, no distortion);
    `focal=None` keeps SPADES' field of view at other sizes (`f = 1258.6 W / 1280`).
    Ranges of 2 to 10 diameters keep the whole spacecraft (its diameter spans `f / r` pixels, 629 px at 2 D)
    mostly inside a 1280 x 720 frame over a wide depth range; near / medium / far are WDR-6D's thirds of each
    split's observed depth (`talon.geometry.metrics.depth_bin_edges`), recorded in the dataset card.
    `craft='random'` draws a new spacecraft per sequence, labelled with the canonical box's corners
    (`talon.data.synthetic.random_craft`): pretraining data that holds no keypoint label of the target.
    The target is the embedded one named `target` (`talon.data.synthetic.spacecraft.TARGETS`), or the mesh
    file `mesh` (`talon.data.synthetic.mesh`: `scale` metres per mesh unit; keypoints from the JSON file
    `keypoints`, in mesh units, else `num_keypoints` by farthest-point sampling on its vertices).
    """

    format: Literal[FORMATS] = "spades"
    craft: Literal[CRAFTS] = "target"
    target: Literal[TARGET_NAMES] = DEFAULT_TARGET
    mesh: str | None = None
    keypoints: str | None = None
    scale: Positive = 1.0
    num_keypoints: Annotated[int, Field(ge=4)] = MESH_KEYPOINTS
    sequences: Count = 20
    frames: Count = 100
    seed: Annotated[int, Field(ge=0)] = 0
    width: Count = 1280
    height: Count = 720
    focal: Positive | None = None
    fps: Positive = 10.0
    range_min: Positive = 2.0
    range_max: Positive = 10.0
    profiles: Annotated[tuple[Literal[PROFILES], ...], Field(min_length=1)] = PROFILES
    fly_around_deg: Interval = (20.0, 60.0)
    tumble_rate_deg_s: Interval = (2.0, 12.0)
    nutation_deg: Interval = (5.0, 40.0)
    sun_phase_deg: Interval = (5.0, 95.0)
    drift: Share = 0.15
    earth_rate: Share = 0.35
    star_density: Positive = 500.0
    hard_rate: Share = 0.1
    eclipse_share: Share = 0.5
    exposure_jitter: NonNegative = 0.35
    read_noise: NonNegative = 2.0
    shot_noise: NonNegative = 0.5
    jpeg_quality: Annotated[int, Field(ge=1, le=100)] = 95
    visibility_tolerance: NonNegative = 0.03
    split_fractions: tuple[Share, Share, Share] = (0.7, 0.15, 0.15)
    dense: bool = False  # also write each frame's dense labels, `<frame>.dense.png` (`talon.data.dense`)
    dense_kind: Literal[DENSE_KINDS] = "normals"  # the vectors those labels hold (`talon.data.dense`)
    frame_cues: bool = False  # random craft show their frame in large parts (`talon.data.synthetic.random_craft`)

    @model_validator(mode="after")
    def _orders(self) -> SynthConfig:
        if self.range_min >= self.range_max:
            raise ValueError(f"range_min: must be below range_max, got {self.range_min} >= {self.range_max}")
        for name in ("fly_around_deg", "tumble_rate_deg_s", "nutation_deg", "sun_phase_deg"):
            low, high = getattr(self, name)
            if low > high:
                raise ValueError(f"{name}: must be (low, high) with low <= high, got {(low, high)}")
        if self.frame_cues and self.craft != "random":
            raise ValueError("frame_cues: shapes random craft; it needs craft='random'")
        if self.mesh is not None and self.craft == "random":
            raise ValueError("mesh: is a target; craft='random' draws its own crafts")
        if self.mesh is not None and self.target != DEFAULT_TARGET:
            raise ValueError(f"target: {self.target!r} is an embedded target; mesh replaces it, give one of them")
        mesh_only = [name for name, given in (("keypoints", self.keypoints is not None), ("scale", self.scale != 1.0),
                                              ("num_keypoints", self.num_keypoints != MESH_KEYPOINTS)) if given]
        if mesh_only and self.mesh is None:
            raise ValueError(f"{mesh_only[0]}: describes a mesh target; it needs mesh")
        if self.dense_kind != "normals" and not self.dense:
            raise ValueError("dense_kind: describes the dense labels; it needs dense")
        if not np.isclose(sum(self.split_fractions), 1.0):
            raise ValueError(f"split_fractions: must sum to 1, got {self.split_fractions}")
        return self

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

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON-ready values (tuples become lists)."""
        return self.model_dump(mode="json")

    def replace(self, **changes: object) -> SynthConfig:
        """A validated copy with some fields changed; unknown names raise ValueError naming them."""
        unknown = sorted(set(changes) - set(type(self).model_fields))
        if unknown:
            raise InputError(f"unknown generator parameter(s) {unknown}")
        return validated(SynthConfig, {**self.model_dump(), **changes}, source="generator parameters")
