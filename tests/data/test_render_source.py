"""The on-the-fly training source (`data.source: render`): crops rendered directly against the shards' crops of
the same frames, the stream's seeding, and a training run that consumes it."""

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from talon.cli.errors import InputError
from talon.config.schema import load_config
from talon.data.clips import Augment, ClipLoader, train_clips
from talon.data.dense import decode_dense
from talon.data.formats import read_dataset
from talon.data.formats.base import CARD
from talon.data.render_source import (
    RenderLoader,
    render_config,
    render_index,
    render_sequence_id,
)
from talon.data.shards import ShardSpec, keypoint_model, read_manifest, write_shards
from talon.data.synthetic import SynthConfig, generate
from talon.data.synthetic.crop_render import CropRenderer
from talon.data.synthetic.spacecraft import TARGETS
from talon.geometry.camera import project
from talon.geometry.crop import crop_from_bbox, denormalize
from talon.geometry.rotations import quat_to_matrix

S, T = 128, 4
# A plain black sky (no stars, no Earth), no hard frames and no sensor noise: the pixels that differ between
# the two paths are then the spacecraft's own.
PLAIN = {"star_density": 1e-6, "earth_rate": 0.0, "hard_rate": 0.0, "read_noise": 0.0, "shot_noise": 0.0}


@pytest.fixture(scope="module")
def plain(tmp_path_factory) -> tuple[SynthConfig, Path]:
    """A plain-sky dataset (3 sequences x 4 frames at 480 x 270: one training sequence) and its training shards
    cut as `talon shard --crop bbox` cuts them."""
    cfg = SynthConfig(format="spades", sequences=3, frames=T, width=480, height=270, seed=5, **PLAIN)
    root = generate(tmp_path_factory.mktemp("plain") / "data", cfg, workers=1, progress=False)
    shards = root.parent / "shards"
    write_shards(read_dataset(root, "spades", "train"), shards, ShardSpec(size=S, crop="bbox", margin=0.15), workers=1)
    return cfg, shards


def _refs(ids: list[int], files: list[str], frames: list[int], epoch: int = 0) -> dict[str, np.ndarray]:
    """A `map_batches` batch of clip references."""
    return {"clip_id": np.array(ids), "file": np.array(files), "frames": np.array([frames] * len(ids)),
            "counted": np.ones((len(ids), len(frames)), bool), "epoch": np.full(len(ids), epoch)}


def _low_pass(image: np.ndarray) -> np.ndarray:
    return cv2.GaussianBlur(image.astype(np.float32), (0, 0), 1.5)


def test_a_clip_rendered_at_crop_size_matches_the_shards_crop_of_the_full_frame(plain):
    """One clip both ways: the pre-rendered 480 x 270 frames cut by the shard writer, and the same sequence of the
    same config rendered directly as crops. Same crop, same labels (the keypoints of the shards are the reader's
    projection of the label pose, mapped by the stored crop), and near-identical pixels: on the spacecraft's
    pixels, the mean absolute difference of the two images low-passed at 1.5 px (sub-pixel texture and glints are
    sampled at other points) is under 10 % of the spacecraft's mean brightness (4.6-7.0 % here), the mean
    brightness agrees within 15 %, and the sky around it is black in both. The direct crop moved by 2 px fails
    that tolerance (11.8-12.6 % here), so it tells a misplaced crop apart."""
    cfg, shards = plain
    manifest = read_manifest(shards)
    (entry,) = manifest["files"]
    index = int(entry["path"].split("seq_")[1].removesuffix(".parquet"))  # the training sequence's generator index
    frames = list(range(T))
    shard = ClipLoader(str(shards))(_refs([0], [entry["path"]], frames))
    direct = RenderLoader(str(shards), cfg)(_refs([0], [render_sequence_id(index)], frames))
    renderer = CropRenderer(cfg, index, frames, S)
    points = keypoint_model(manifest).points
    differences, shifted = [], []
    for i in frames:
        # Labels: the shard's, and an independent derivation from the shard's pose and the camera.
        kp_shard, kp_direct = (denormalize(b["keypoints"][0, i], S) for b in (shard, direct))
        assert np.abs(kp_direct - kp_shard).max() < 0.5
        uv = project(points, quat_to_matrix(shard["q"][0, i]), shard["t"][0, i], cfg.camera)
        inside = np.clip(uv, 0, [cfg.width - 1, cfg.height - 1])
        crop = crop_from_bbox(np.concatenate([inside.min(0), inside.max(0)]), S, 0.15)
        np.testing.assert_allclose(direct["crop"][0, i], crop.to_array(), atol=1e-6)
        np.testing.assert_allclose(kp_direct, crop.forward(uv), atol=1e-3)
        np.testing.assert_allclose(direct["q"][0, i], shard["q"][0, i], atol=1e-6)
        np.testing.assert_allclose(direct["t"][0, i], shard["t"][0, i], atol=1e-6)
        assert np.mean(direct["visibility"][0, i] != shard["visibility"][0, i]) <= 0.15
        # Pixels, on the spacecraft as the direct render draws it.
        layer = renderer.frame(i).layer
        craft = np.zeros((S, S), bool)
        craft[layer.y0:layer.y0 + layer.mask.shape[0], layer.x0:layer.x0 + layer.mask.shape[1]] = layer.mask
        sky = ~cv2.dilate(craft.astype(np.uint8), np.ones((7, 7), np.uint8)).astype(bool)
        a, b = _low_pass(direct["image"][0, i]), _low_pass(shard["image"][0, i])
        brightness = b[craft].mean()
        assert brightness > 10  # the comparison is about a lit spacecraft, not two black frames
        differences.append(np.abs(a - b)[craft].mean() / brightness)
        assert abs(a[craft].mean() / brightness - 1) < 0.15
        assert direct["image"][0, i][sky].mean() < 2 and shard["image"][0, i][sky].mean() < 2
        shifted.append(np.abs(np.roll(a, 2, axis=1) - b)[craft].mean() / brightness)
    assert max(differences) < 0.10
    assert min(shifted) > 0.10


def _both_ways(cfg: SynthConfig, root: Path) -> tuple[dict, dict, CropRenderer]:
    """Frames 0..T-1 of the training sequence of a dataset made with `cfg`: the shards' crops, the direct crops."""
    data = generate(root / "data", cfg, workers=1, progress=False)
    shards = root / "shards"
    write_shards(read_dataset(data, "spades", "train"), shards, ShardSpec(size=S), workers=1)
    (entry,) = read_manifest(shards)["files"]
    index = int(entry["path"].split("seq_")[1].removesuffix(".parquet"))
    frames = list(range(T))
    return (ClipLoader(str(shards))(_refs([0], [entry["path"]], frames)),
            RenderLoader(str(shards), cfg)(_refs([0], [render_sequence_id(index)], frames)),
            CropRenderer(cfg, index, frames, S))


def _sky(renderer: CropRenderer, i: int) -> np.ndarray:
    """The crop's pixels `(S, S)` more than 4 px from the spacecraft."""
    layer = renderer.frame(i).layer
    craft = np.zeros((S, S), np.uint8)
    craft[layer.y0:layer.y0 + layer.mask.shape[0], layer.x0:layer.x0 + layer.mask.shape[1]] = layer.mask
    return ~cv2.dilate(craft, np.ones((9, 9), np.uint8)).astype(bool)


def test_the_stars_and_the_earth_seen_through_the_crop_are_the_frames(tmp_path):
    """The sky of the direct crops against the shards' crops of the same frames. Stars (points of the frame,
    splatted into the crop): the same stars at the same places, correlation of the low-passed skies above 0.8
    (0.94-0.99 here) where the direct sky moved by 3 px falls below 0.5 (about 0.2), and 50-125 % of the shards'
    light (69-82 % here: faint stars spread over more pixels lose more to rounding). The Earth (a canvas at a
    quarter of the camera's resolution): its mean brightness within 10 %, its pixels within 12 % of it."""
    base = {**PLAIN, "width": 1280, "height": 720, "exposure_jitter": 0.0}
    stars = SynthConfig(sequences=3, frames=T, seed=21, **{**base, "star_density": 3000.0})
    shard, direct, renderer = _both_ways(stars, tmp_path / "stars")
    for i in range(T):
        sky = _sky(renderer, i)
        a, b = (cv2.GaussianBlur(x[0, i].mean(-1).astype(np.float32), (0, 0), 1.0) for x in (shard["image"],
                                                                                             direct["image"]))
        assert np.corrcoef(a[sky], b[sky])[0, 1] > 0.8
        assert np.corrcoef(a[sky], np.roll(b, 3, axis=1)[sky])[0, 1] < 0.5
        assert 0.5 < b[sky].sum() / a[sky].sum() < 1.25
    earth = SynthConfig(sequences=3, frames=T, seed=21, **{**base, "earth_rate": 1.0})
    shard, direct, renderer = _both_ways(earth, tmp_path / "earth")
    for i in range(T):
        sky = _sky(renderer, i)
        a, b = (x[0, i].astype(float)[sky] for x in (shard["image"], direct["image"]))
        assert a.mean() > 20 and abs(b.mean() / a.mean() - 1) < 0.10
        assert np.abs(a - b).mean() < 0.12 * a.mean()


def test_the_rendered_clips_have_the_shard_clips_keys_dtypes_and_shapes(plain):
    cfg, shards = plain
    augment = Augment(rotate_deg=10.0)
    ref = train_clips(shards, T, (1,), 0, 0)[0]
    shard = ClipLoader(str(shards), augment)(_refs([0], [ref["file"]], ref["frames"]))
    direct = RenderLoader(str(shards), render_config(shards, 0), augment)(
        _refs([0], [render_sequence_id(render_index(0, 0))], ref["frames"]))
    assert direct.keys() == shard.keys()
    for key in shard:
        assert direct[key].shape == shard[key].shape, key
        if key == "sequence":  # ids of their own width: `render_...` against the dataset's `seq_...`
            assert direct[key].dtype.kind == shard[key].dtype.kind == "U"
        else:
            assert direct[key].dtype == shard[key].dtype, key
    assert np.abs(direct["rotation"]).max() > 0  # the shards' augmentation ran on the rendered clip
    assert (direct["sequence"] == render_sequence_id(0)).all()


def test_a_seed_gives_the_same_stream_and_every_clip_is_a_new_sequence(plain):
    cfg, shards = plain
    frames = [0, 1, 2, 3]
    ids = [render_sequence_id(render_index(e, c)) for e, c in ((0, 0), (0, 1), (1, 0))]
    first = RenderLoader(str(shards), render_config(shards, 0), Augment())(_refs([0, 1, 0], ids, frames))
    again = RenderLoader(str(shards), render_config(shards, 0), Augment())(_refs([0, 1, 0], ids, frames))
    for key in first:
        np.testing.assert_array_equal(first[key], again[key], err_msg=key)
    images, q = first["image"].astype(int), first["q"]
    # Clip 1 of epoch 0 and clip 0 of epoch 1 are other sequences than clip 0 of epoch 0: other poses, pixels.
    for other in (1, 2):
        assert np.abs(images[0] - images[other]).mean() > 1
        assert np.abs(q[0] - q[other]).max() > 1e-3
    assert len(set(ids)) == 3
    other_seed = RenderLoader(str(shards), render_config(shards, 1), Augment())(_refs([0], ids[:1], frames))
    assert np.abs(other_seed["q"][0] - q[0]).max() > 1e-3
    # The training stream never renders the dataset's own sequences: its seed is not the dataset's.
    assert render_config(shards, 0).seed != cfg.seed and render_config(shards, 0).replace(seed=cfg.seed) == cfg


def test_render_config_rejects_shards_of_a_dataset_without_a_generator_config(plain, tmp_path):
    cfg, _ = plain
    with pytest.warns(UserWarning, match="split"):  # one sequence: no validation or test split
        root = generate(tmp_path / "data", cfg.replace(sequences=1), workers=1, progress=False)
    shards = tmp_path / "shards"
    write_shards(read_dataset(root, "spades", "train"), shards, ShardSpec(size=S), workers=1)
    card = json.loads((root / CARD).read_text())
    (root / CARD).unlink()
    with pytest.raises(InputError, match=r"dataset_card.json: not found; data.source=render"):
        render_config(shards, 0)
    # A card whose generator config names another target than the one the shards are labelled with.
    other = next(name for name in TARGETS if name != card["config"]["target"])
    (root / CARD).write_text(json.dumps({**card, "config": {**card["config"], "target": other}}))
    with pytest.raises(InputError, match=r"target has other keypoints than the shards"):
        render_config(shards, 0)


def test_the_dense_labels_rendered_at_crop_size_match_the_shards_crop_of_the_full_frame(tmp_path):
    """A dense dataset's training clip both ways (`model.dense_head` on `data.source: render`): the shards' dense
    crops (the full frame's labels through the crop's area filter) against the crop renderer's. Coverage: the two
    masks overlap with IoU above 0.85 (0.94-0.98 here) and the covered share agrees within 10 %; normals: where both
    cover the pixel fully and lies 2 px or more inside one face of the direct render (the shard's filter blends the
    normals across face edges), at least 98 % of the pixels agree within 18 deg (cosine above 0.95; all of them
    here), where the normals turned by a half turn about the optical axis agree on under 30 % (none here). The
    config accepts the pairing."""
    assert load_config("tiny_cpu", ["data.source=render", "model.dense_head=true"]).model.dense_head
    cfg = SynthConfig(format="spades", sequences=3, frames=T, width=480, height=270, seed=5, dense=True, **PLAIN)
    root = generate(tmp_path / "data", cfg, workers=1, progress=False)
    shards = tmp_path / "shards"
    write_shards(read_dataset(root, "spades", "train"), shards, ShardSpec(size=S, dense=True), workers=1)
    (entry,) = read_manifest(shards)["files"]
    index = int(entry["path"].split("seq_")[1].removesuffix(".parquet"))
    frames = list(range(T))
    shard = ClipLoader(str(shards))(_refs([0], [entry["path"]], frames))
    direct = RenderLoader(str(shards), cfg)(_refs([0], [render_sequence_id(index)], frames))
    renderer = CropRenderer(cfg, index, frames, S)
    assert direct["dense"].shape == shard["dense"].shape == (1, T, S, S, 4)
    assert direct["dense"].dtype == shard["dense"].dtype == np.uint8
    for i in frames:
        (n_a, c_a), (n_b, c_b) = (decode_dense(x["dense"][0, i]) for x in (shard, direct))
        a, b = c_a > 0.5, c_b > 0.5
        assert (a & b).sum() / (a | b).sum() > 0.85
        assert abs(c_b.sum() / c_a.sum() - 1) < 0.10
        layer = renderer.frame(i).layer
        face = np.full((S, S), -1.0, np.float32)
        face[layer.y0:layer.y0 + layer.face.shape[0], layer.x0:layer.x0 + layer.face.shape[1]] = layer.face
        square = np.ones((5, 5), np.uint8)
        inside_face = cv2.erode(face, square) == cv2.dilate(face, square)
        full = (c_a > 0.99) & (c_b > 0.99) & inside_face
        unit_a = n_a[full] / np.linalg.norm(n_a[full], axis=1, keepdims=True)
        unit_b = n_b[full] / np.linalg.norm(n_b[full], axis=1, keepdims=True)
        turned = unit_b * [-1.0, -1.0, 1.0]
        agree, agree_turned = (np.mean(np.sum(unit_a * u, axis=1) > 0.95) for u in (unit_b, turned))
        assert full.sum() > 500 and agree > 0.98 and agree_turned < 0.3
