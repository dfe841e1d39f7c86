"""Random spacecraft for pretraining: a new craft per sequence, filling the canonical box, labelled with its
corners, never the target."""

from __future__ import annotations

import itertools
import json

import numpy as np
import pytest

from talon.data.formats import read_dataset
from talon.data.synthetic import SynthConfig, generate
from talon.data.synthetic.materials import MATERIALS
from talon.data.synthetic.random_craft import CANONICAL_HALF, random_spacecraft
from talon.data.synthetic.sequence import SequenceRenderer, assets

HALF = np.array([1.0, 2.5, 1.0])  # the canonical box, restated: corners at +-1 m, +-2.5 m, +-1 m
CORNERS = np.array(list(itertools.product((1, -1), repeat=3)), float) * HALF


def _rot180(axis: int) -> np.ndarray:
    """The box symmetry: a half turn about body axis `axis`."""
    d = -np.ones(3)
    d[axis] = 1.0
    return np.diag(d)


@pytest.mark.parametrize("seed", range(6))
def test_each_craft_fills_the_box_and_no_half_turn_maps_it_onto_itself(seed: int) -> None:
    craft = random_spacecraft(np.random.default_rng(seed))
    v = craft.mesh.vertices
    assert np.allclose(v.min(0), -HALF) and np.allclose(v.max(0), HALF)
    assert np.allclose(craft.keypoints, CORNERS) and len(craft.names) == 8
    assert craft.diameter == pytest.approx(2 * np.linalg.norm(HALF))
    assert np.allclose(np.linalg.norm(craft.mesh.normals, axis=1), 1.0)
    for axis in range(3):
        turned = v @ _rot180(axis).T
        # Distance from each turned vertex to the nearest original one: a symmetric craft would give all 0.
        nearest = np.sqrt(((turned[:, None, :] - v[None, :, :]) ** 2).sum(-1)).min(1)
        assert nearest.max() > 0.05, f"seed {seed}: symmetric under a half turn about axis {axis}"


def test_crafts_differ_between_draws_and_from_the_target() -> None:
    a, b = (random_spacecraft(np.random.default_rng(s)) for s in (0, 1))
    assert a.mesh.vertices.shape != b.mesh.vertices.shape or not np.allclose(a.mesh.vertices, b.mesh.vertices)
    target, _ = assets()
    assert target.names != a.names and len(target.keypoints) != len(a.keypoints)
    assert CANONICAL_HALF.tolist() == HALF.tolist()


def test_a_random_craft_dataset_has_one_box_keypoint_model_and_a_craft_per_sequence(tmp_path) -> None:
    cfg = SynthConfig(craft="random", sequences=4, frames=2, width=160, height=160, seed=3)
    root = generate(tmp_path / "rc", cfg, workers=1, progress=False)
    model = json.loads((root / "keypoints.json").read_text())
    assert np.allclose(model["keypoints_3d"], CORNERS)
    ds = read_dataset(root, "spades", "train")
    frames = [f for seq in ds.sequences for f in seq.frames]
    # Box corners are virtual: visible exactly when projected inside the image, whatever surface hides them.
    for frame in frames:
        uv = frame.keypoints_2d  # the reader's projection of the label pose
        inside = (uv[:, 0] >= -0.5) & (uv[:, 0] < 159.5) & (uv[:, 1] >= -0.5) & (uv[:, 1] < 159.5)
        assert np.array_equal(frame.visibility, inside)
    meshes = [SequenceRenderer(cfg, i).craft.mesh.vertices for i in range(4)]
    assert len({m.shape for m in meshes}) > 1 or not all(np.allclose(meshes[0], m) for m in meshes[1:])
    with pytest.raises(ValueError, match=r"craft\n.*'target' or 'random'"):  # pydantic's own message
        SynthConfig(craft="other")


def _dish_x(craft) -> float:
    """The mean body x of the dish (the only two-sided faces), NaN without one."""
    dish = craft.mesh.faces[craft.mesh.two_sided]
    return float(craft.mesh.vertices[dish.ravel(), 0].mean()) if len(dish) else float("nan")


def _cells_facing_minus_z(craft) -> bool:
    """Whether any solar-cell face (only wings carry cells) looks towards -z."""
    mesh = craft.mesh
    return bool(((mesh.material == MATERIALS.index("solar_cell")) & (mesh.normals[:, 2] < -0.5)).any())


def test_frame_cues_give_every_craft_a_dish_on_the_plus_x_side_and_cells_only_on_plus_z() -> None:
    framed = [random_spacecraft(np.random.default_rng(s), frame_cues=True) for s in range(200)]
    plain = [random_spacecraft(np.random.default_rng(s)) for s in range(200)]
    dish_framed, dish_plain = np.array([_dish_x(c) for c in framed]), np.array([_dish_x(c) for c in plain])
    assert not np.isnan(dish_framed).any()
    # The boom leans 0.2-0.35 bus widths to +x; a dish overhanging the bus can move the box centre past it.
    assert (dish_framed > 0).sum() >= 195
    # Without the cues: a dish on 70 % of crafts, on either side (the plain draws measured 128 and 62 of 128).
    assert 100 <= (~np.isnan(dish_plain)).sum() <= 160 and (dish_plain > 0).sum() <= 0.7 * (~np.isnan(dish_plain)).sum()
    assert not any(_cells_facing_minus_z(c) for c in framed) and any(_cells_facing_minus_z(c) for c in plain[:6])
    for craft in framed[:6]:
        assert np.allclose(craft.mesh.vertices.min(0), -HALF) and np.allclose(craft.keypoints, CORNERS)


def test_without_frame_cues_a_seed_draws_the_craft_earlier_datasets_hold() -> None:
    """The shipped stand-in's data stays reproducible: vertex counts and sums of seeds 0-3, recorded from the
    generator before frame cues existed."""
    recorded = {0: (168, -43.326013316), 1: (488, 139.702533631), 2: (440, 594.98833527), 3: (240, -53.279597996)}
    for seed, (count, total) in recorded.items():
        vertices = random_spacecraft(np.random.default_rng(seed)).mesh.vertices
        assert (len(vertices), round(float(vertices.sum()), 6)) == (count, round(total, 6))


def test_frame_cues_need_random_craft() -> None:
    with pytest.raises(ValueError, match="frame_cues: shapes random craft; it needs craft='random'"):
        SynthConfig(craft="target", frame_cues=True)
