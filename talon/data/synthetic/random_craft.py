"""Randomised spacecraft for pretraining (`SynthConfig.craft = 'random'`): a new geometry and set of materials
for every sequence, none of them the default target, all labelled with one generic keypoint model.

Each craft is assembled from parts (a box or prism bus, 0-2 solar wings of independent spans, an optional
off-axis boom with a dish, instruments on random faces, and always a dark star-tracker box on the +x face, so
that no craft maps onto itself under the box's symmetries), then scaled per axis into the canonical box
`CANONICAL_HALF`. The keypoints are that box's 8 corners (generic, as SwissCube's are): every random craft
shares them, so a pretraining dataset has one keypoint model and the whole training pipeline applies as is.
The corners are virtual points, mostly off the surface; a generator in this mode marks them visible whenever
they are in front of the camera and inside the image.

With `frame_cues` every craft also shows its frame in large parts, so that its corners can be named (the
named-corner loss, `loss.symmetric=false`), not only found up to the box's symmetries: the boom and dish are
always there and lean towards +x, and the wings' -z faces are always panel backs (their +z faces are cells).
The small star tracker alone decides the half turn about z in only the views that show it. Without the flag
the draws are those of earlier datasets, which stay reproducible.
"""

from __future__ import annotations

import itertools

import numpy as np

from talon.data.synthetic.spacecraft import Spacecraft, _Builder

CANONICAL_HALF = np.array([1.0, 2.5, 1.0])  # metres: half extents of the box every random craft fills
PAINTS = ("mli_gold", "mli_silver", "white_paint", "black_anodised", "panel_back")
FACES = ("+x", "-x", "+y", "-y", "+z", "-z")


def box_keypoints() -> tuple[np.ndarray, tuple[str, ...]]:
    """The canonical box's corners `(8, 3)` (metres, body frame) and their names (`box_+x+y+z`, ...)."""
    signs = list(itertools.product((1, -1), repeat=3))
    names = tuple("box_" + "".join(f"{'+' if s > 0 else '-'}{a}" for s, a in zip(sign, "xyz", strict=True))
                  for sign in signs)
    return np.array(signs, np.float64) * CANONICAL_HALF, names


def canonical_box() -> Spacecraft:
    """The canonical box itself as a spacecraft: the keypoint model a random-craft dataset is written with."""
    b = _Builder()
    b.box([0.0, 0.0, 0.0], tuple(2 * CANONICAL_HALF), "white_paint")
    return _finish(b)


def _on_face(rng: np.random.Generator, bus: np.ndarray, face: str, size: np.ndarray) -> np.ndarray:
    """The centre of a box of `size` standing on `face` of the bus `(3,)` (full sizes), at a random spot."""
    axis, sign = "xyz".index(face[1]), 1.0 if face[0] == "+" else -1.0
    centre = rng.uniform(-0.35, 0.35, 3) * bus
    centre[axis] = sign * (bus[axis] + size[axis]) / 2
    return centre


def random_spacecraft(rng: np.random.Generator, frame_cues: bool = False) -> Spacecraft:
    """One random craft drawn from `rng`, scaled into the canonical box, with the box-corner keypoints;
    `frame_cues` fixes the parts that show its frame (module docstring)."""
    b = _Builder()
    bus = rng.uniform([0.6, 0.6, 0.6], [1.6, 1.6, 1.8])
    body = str(rng.choice(PAINTS))
    if rng.random() < 0.25:
        b.prism([0.0, 0.0, -bus[2] / 2], [0.0, 0.0, bus[2] / 2], float(bus[:2].min()) / 2, int(rng.integers(6, 10)),
                body)
    else:
        faces = rng.choice(FACES, size=int(rng.integers(0, 4)), replace=False)
        b.box([0.0, 0.0, 0.0], tuple(bus), body, {str(f): str(rng.choice(PAINTS)) for f in faces})
    wings = {0: [], 1: [float(rng.choice([1.0, -1.0]))], 2: [1.0, -1.0]}[int(rng.choice(3, p=[0.1, 0.2, 0.7]))]
    for sign in wings:
        root, span, width = bus[1] / 2 + rng.uniform(0.05, 0.4), rng.uniform(0.8, 2.6), rng.uniform(0.4, 1.2)
        b.box([0.0, sign * (bus[1] / 2 + root) / 2, 0.0], (0.05, root - bus[1] / 2, 0.05), "white_paint")
        back = "panel_back" if frame_cues else str(rng.choice(["panel_back", "solar_cell"]))
        b.box([0.0, sign * (root + span / 2), 0.0], (width, span, 0.03), "white_paint",
              {"+z": "solar_cell", "-z": back})
    if rng.random() < 0.7 or frame_cues:
        lean = rng.uniform(-0.3, 0.3)
        lean = 0.2 + abs(lean) / 2 if frame_cues else lean  # towards +x: 0.2 to 0.35 of the bus
        base = np.array([lean * bus[0], rng.uniform(-0.3, 0.3) * bus[1], bus[2] / 2])
        top = base + [0.0, 0.0, rng.uniform(0.3, 1.0)]
        b.prism(base, top, 0.035, 8, "white_paint")
        radius = rng.uniform(0.15, 0.5)
        b.dish(top, radius, radius * rng.uniform(0.15, 0.35), 3, 16, str(rng.choice(["white_paint", "mli_silver"])))
    tracker = np.array([0.12, 0.15, 0.15])
    b.box(_on_face(rng, bus, "+x", tracker), tuple(tracker), "black_anodised")
    for _ in range(int(rng.integers(1, 6))):
        size = rng.uniform(0.08, 0.4, 3)
        b.box(_on_face(rng, bus, str(rng.choice(FACES)), size), tuple(size), str(rng.choice(PAINTS)))
    return _finish(b)


def _finish(b: _Builder) -> Spacecraft:
    """Scale the collected polygons per axis into the canonical box (centred), then build the mesh: normals,
    planes and texture axes are computed from the scaled polygons, so they stay exact."""
    points = np.concatenate(b.polys)
    lo, hi = points.min(0), points.max(0)
    scale = CANONICAL_HALF / ((hi - lo) / 2)
    b.polys = [(p - (lo + hi) / 2) * scale for p in b.polys]
    keypoints, names = box_keypoints()
    return Spacecraft(mesh=b.build(), keypoints=keypoints, names=names,
                      diameter=float(2 * np.linalg.norm(CANONICAL_HALF)))
