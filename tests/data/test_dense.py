"""Dense labels (`talon.data.dense`), normals and object coordinates: rendered, written beside each frame,
sharded and jittered like the image, and the dense head's loss (`talon.model.dense`) on closed-form cases."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from talon.cli.errors import InputError
from talon.cli.main import main
from talon.config.schema import load_config
from talon.data.clips import Augment, ClipLoader, eval_clips, train_clips
from talon.data.dense import decode_dense, dense_path, encode_dense, read_dense, to_body_frame, turn_dense
from talon.data.formats import DatasetError, read_dataset
from talon.data.formats.base import CARD
from talon.data.shard_splits import check_dense_kind
from talon.data.shards import ShardSpec, write_shards
from talon.data.synthetic import SynthConfig
from talon.data.synthetic.crop_render import CropRenderer
from talon.data.synthetic.materials import crinkle_texture
from talon.data.synthetic.random_craft import CANONICAL_HALF, canonical_box
from talon.data.synthetic.render import dense_labels, render
from talon.data.synthetic.shading import Lighting
from talon.geometry.crop import CropTransform, turn
from talon.geometry.rotations import matrix_to_quat
from talon.model.dense import SUB, DenseHead, dense_loss
from talon.model.summary import parameter_table

SIZE = 64


@pytest.fixture(scope="module")
def dense_data(tmp_path_factory):
    """Through the CLI flags a user gives: `talon synth --dense`."""
    out = tmp_path_factory.mktemp("dense") / "data"
    assert main(["synth", "--out", str(out), "--craft", "random", "--sequences", "3", "--frames", "3", "--width",
                 "160", "--height", "160", "--seed", "3", "--dense", "--workers", "1", "--quiet"]) == 0
    return out


@pytest.fixture(scope="module")
def dense_shards(dense_data, tmp_path_factory):
    """`talon shard --dense`."""
    out = tmp_path_factory.mktemp("dense-shards") / "train"
    assert main(["shard", "--data", str(dense_data), "--format", "spades", "--split", "train", "--out", str(out),
                 "--size", str(SIZE), "--dense", "--workers", "1"]) == 0
    return out


def test_the_encoding_of_a_head_on_face_and_of_the_background():
    normals = np.array([[[0.0, 0.0, -1.0], [0.0, 0.0, 0.0]]])
    encoded = encode_dense(normals, np.array([[1.0, 0.0]]))
    np.testing.assert_array_equal(encoded, [[[128, 128, 1, 255], [128, 128, 128, 0]]])
    # Half a pixel of spacecraft, as resampling gives it: the mean of the two pixels.
    vec, coverage = decode_dense(encoded.astype(np.float32).mean(axis=1))
    np.testing.assert_allclose(vec, [[0.0, 0.0, -0.5]], atol=1e-6)
    np.testing.assert_allclose(coverage, [0.5])


def test_a_box_seen_face_on_shows_one_normal_over_its_projected_area():
    # Body +x points at the camera (R maps it to camera -z): only the +x face (2.5 x 1 m half extents along body
    # y and z) is seen, head-on. Its normal is (0, 0, -1) in the camera frame; (1, 0, 0) would be the body
    # frame's, (0, 0, 1) the rotation applied the wrong way round.
    cam = SynthConfig(width=320, height=320).camera
    R, t = np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]]), np.array([0.0, 0.0, 10.0])
    light = Lighting(sun=np.array([0.0, 0.0, -1.0]), intensity=1.0, ambient=np.zeros(3))
    layer = render(canonical_box(), crinkle_texture(), R, t, cam, light)
    vec, coverage = decode_dense(layer.dense_labels(cam.width, cam.height))
    covered = coverage > 0.5
    np.testing.assert_allclose(vec[covered], np.tile([0.0, 0.0, -1.0], (covered.sum(), 1)), atol=1 / 127)
    np.testing.assert_allclose(vec[~covered], 0.0, atol=1 / 127)
    f, depth = cam.K[0, 0], t[2] - CANONICAL_HALF[0]
    area = (2 * f * CANONICAL_HALF[2] / depth) * (2 * f * CANONICAL_HALF[1] / depth)
    assert covered.sum() == pytest.approx(area, rel=0.03)


def test_object_coordinates_of_a_box_seen_face_on_are_the_points_of_its_face():
    # The pose above: body +x at the camera, whose centre is 10 m away, so the +x face lies at depth 9 m. With
    # camera x = body z and camera y = body y, pixel (u, v) sees the face's point x_b = 1, y_b = 9 (v - cy) / f,
    # z_b = 9 (u - cx) / f. The box is centred on the origin, so its object coordinates are those over half its
    # diagonal, |CANONICAL_HALF|. R applied the wrong way round would put the face at x_b = -1.
    cam = SynthConfig(width=320, height=320).camera
    R, t = np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]]), np.array([0.0, 0.0, 10.0])
    light = Lighting(sun=np.array([0.0, 0.0, -1.0]), intensity=1.0, ambient=np.zeros(3))
    craft = canonical_box()
    encoded = dense_labels(render(craft, crinkle_texture(), R, t, cam, light), "coords", craft, R, t, cam)
    vec, coverage = decode_dense(to_body_frame(encoded[None], matrix_to_quat(R)[None], np.zeros(1))[0])
    full = coverage == 1.0
    v, u = np.nonzero(full)
    (f, cx), cy = cam.K[0, [0, 2]], cam.K[1, 2]
    expected = np.stack([np.ones(len(u)), 9 * (v - cy) / f, 9 * (u - cx) / f], axis=1)
    np.testing.assert_allclose(vec[full] * np.linalg.norm(CANONICAL_HALF), expected, atol=0.05)
    assert full.sum() > 1000 and (vec[~full] == 0).all()


@pytest.mark.parametrize("craft", [{"craft": "random", "frame_cues": True}, {"craft": "target"}])
def test_the_crop_renderers_object_coordinates_are_points_of_the_faces_each_pixel_shows(craft):
    """Crafts rendered as crops with `dense_kind: coords`: each covered pixel's object coordinates, turned into
    the body frame (`to_body_frame`) and scaled back (`c + s v`, `c` and `s` the centre and half diagonal of the
    craft's vertices' bounding box, derived here), give a point of the face the renderer says the pixel shows:
    on that face's plane and inside its vertices' box, within the uint8 encoding's steps (s / 127 m per axis,
    the rounding done twice). The random crafts are centred on their box; the default target's box centre is off
    its origin, so a wrong centre moves the points off their faces."""
    cfg = SynthConfig(format="spades", **craft, sequences=2, frames=3, width=320, height=240, seed=4, dense=True,
                      dense_kind="coords")
    for index in range(cfg.sequences):
        renderer = CropRenderer(cfg, index, [0, 2], SIZE)
        mesh = renderer.craft.mesh
        lo, hi = mesh.vertices.min(0), mesh.vertices.max(0)
        centre, scale = (lo + hi) / 2, np.linalg.norm(hi - lo) / 2
        step = 2 * np.sqrt(3) * scale / 127
        for i in renderer.frames:
            frame = renderer.frame(i)
            vec, coverage = decode_dense(to_body_frame(renderer.dense(frame)[None], frame.q[None], np.zeros(1))[0])
            full = coverage == 1.0
            assert full.sum() > 50
            layer = frame.layer
            face = np.full((SIZE, SIZE), -1)
            face[layer.y0:layer.y0 + layer.face.shape[0], layer.x0:layer.x0 + layer.face.shape[1]] = layer.face
            faces = face[full]
            points = centre + scale * vec[full]  # (N, 3) body frame
            corners = mesh.vertices[mesh.faces[faces]]  # (N, P, 3)
            outside = np.maximum(corners.min(1) - points, points - corners.max(1)).max(1)
            off_plane = np.abs(np.einsum("ij,ij->i", mesh.normals[faces], points) - mesh.offsets[faces])
            assert outside.max() < step and off_plane.max() < step, (index, i, outside.max(), off_plane.max())


def test_the_generator_writes_unit_normals_facing_the_camera_beside_each_frame(dense_data):
    images = sorted(dense_data.glob("*/*/images/*.jpg"))
    assert len(images) == 9
    K = SynthConfig(width=160, height=160).camera.K
    for image in images:
        vec, coverage = decode_dense(read_dense(dense_path(image), 160, 160))
        full = coverage == 1.0
        assert full.any()
        np.testing.assert_allclose(np.linalg.norm(vec[full], axis=1), 1.0, atol=0.02)
        # A visible surface faces the camera: its normal points against the pixel's viewing ray.
        v, u = np.nonzero(full)
        rays = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones(len(u))], axis=1)
        assert ((vec[full] * rays).sum(axis=1) < 0.02).all()


def test_shards_without_the_dense_labels_name_the_missing_file(dense_data, tmp_path):
    ds = read_dataset(dense_data, "spades", "train")
    missing = dense_path(ds.sequences[0].frames[1].image)
    moved = tmp_path / "moved.png"
    missing.rename(moved)
    try:
        with pytest.raises(DatasetError, match=rf"{missing.name}: dense labels not found.*--dense"):
            write_shards(ds, tmp_path / "shards", ShardSpec(size=SIZE, dense=True), workers=1)
    finally:
        moved.rename(missing)
    assert not (tmp_path / "shards").exists()


def _centroid(coverage: np.ndarray) -> np.ndarray:
    """Coverage-weighted centre `(x, y)` in pixel coordinates."""
    ys, xs = np.indices(coverage.shape)
    return np.array([(xs * coverage).sum(), (ys * coverage).sum()]) / coverage.sum()


@pytest.mark.parametrize("augment", [None, Augment(), Augment(rotate_deg=180.0)])
def test_loaded_dense_labels_lie_where_the_crop_maps_the_frame_labels(dense_data, dense_shards, augment):
    ds = read_dataset(dense_data, "spades", "train")
    frames = {(s.id, f.index): f for s in ds.sequences for f in s.frames}
    clip = (train_clips(dense_shards, 2, (1,), 0, 0) if augment else eval_clips(dense_shards, 2))[0]
    batch = ClipLoader(str(dense_shards), augment=augment)({k: np.array([clip[k]], dtype=object) for k in clip})
    assert batch["dense"].shape == (1, 2, SIZE, SIZE, 4) and batch["dense"].dtype == np.uint8
    for t in range(2):
        f = frames[(str(batch["sequence"][0, t]), int(batch["frame"][0, t]))]
        _, full = decode_dense(read_dense(dense_path(f.image), 160, 160))
        crop = CropTransform.from_array(batch["crop"][0, t], SIZE)
        expected = turn(crop.forward(_centroid(full)[None])[0], batch["rotation"][0, t], SIZE)
        _, coverage = decode_dense(batch["dense"][0, t])
        np.testing.assert_allclose(_centroid(coverage), expected, atol=0.5)
        assert coverage.sum() == pytest.approx(full.sum() * crop.scale**2, rel=0.05)
        vec, _ = decode_dense(batch["dense"][0, t])
        lengths = np.linalg.norm(vec, axis=-1)
        assert (lengths[coverage == 0] < 1.5 / 127).all()  # no spacecraft, no normal
        # A resampled pixel averages unit normals weighted by coverage: never longer than its coverage, and
        # nearly unit inside a face (shorter only on creases between faces).
        assert (lengths <= coverage + 2 / 127).all()
        assert np.median(lengths[coverage > 0.99]) > 0.95


def test_a_quarter_turn_of_the_picture_turns_a_normal_from_plus_x_to_plus_y():
    """Turned clockwise on screen by 90 deg (x right, y down), a face that looked right looks down; depth and
    coverage do not change, and a half-covered pixel keeps its half-length vector."""
    normals = np.array([[[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.6, 0.0, -0.8]]])
    coverage = np.array([[1.0, 1.0, 0.5]])
    vec, cov = decode_dense(turn_dense(encode_dense(normals, coverage), math.pi / 2))
    np.testing.assert_allclose(vec, [[[0.0, 1.0, 0.0], [0.0, 0.0, -1.0], [0.0, 0.3, -0.4]]], atol=1 / 127)
    np.testing.assert_allclose(cov, coverage, atol=1 / 255)


def test_body_frame_normals_name_the_face_whatever_the_pose_and_the_turn():
    """Frame 0 is turned 90 deg about body z (body +x looks along camera +y, down the picture) and its picture
    is then turned 90 deg clockwise; frame 1 is turned 90 deg about body x (body -y faces the camera), unturned.
    Worked by hand: frame 0's body +x face, seen as camera (0, 1, 0) and turned to (-1, 0, 0), is (1, 0, 0) in
    the body; its face toward the camera stays (0, 0, -1). Frame 1's face toward the camera is body (0, -1, 0)
    and its half-covered camera (0, 1, 0) is body (0, 0, -1) at half length. Coverage is unchanged."""
    s = math.sqrt(0.5)
    q = np.array([[[0.0, 0.0, s, s], [s, 0.0, 0.0, s]]])  # (1, 2, 4) xyzw, body -> camera
    angle = np.array([[math.pi / 2, 0.0]])
    camera = np.array([[[0.0, 1.0, 0.0], [0.0, 0.0, -1.0]], [[0.0, 0.0, -1.0], [0.0, 1.0, 0.0]]])  # per frame
    coverage = np.array([[1.0, 1.0], [1.0, 0.5]])
    encoded = np.stack([encode_dense(camera[0:1], coverage[0:1]), encode_dense(camera[1:2], coverage[1:2])])
    encoded[0] = turn_dense(encoded[0], math.pi / 2)  # (2, 1, 2, 4): frame, row, column, channel
    vec, cov = decode_dense(to_body_frame(encoded[None], q, angle))
    np.testing.assert_allclose(vec[0], [[[[1.0, 0.0, 0.0], [0.0, 0.0, -1.0]]], [[[0.0, -1.0, 0.0], [0.0, 0.0, -0.5]]]],
                               atol=2 / 127)
    np.testing.assert_allclose(cov[0], coverage[:, None], atol=1 / 255)


def test_a_crop_past_the_frame_fills_in_the_background(tmp_path):
    """A letterboxed full-frame crop of a wide frame: the rows above and below the frame hold no spacecraft
    and no normal, `(128, 128, 128, 0)`, not black (which decodes to a normal of (-1, -1, -1))."""
    data, shards = tmp_path / "wide", tmp_path / "shards"
    assert main(["synth", "--out", str(data), "--craft", "random", "--sequences", "1", "--frames", "1", "--width",
                 "160", "--height", "80", "--dense", "--workers", "1", "--quiet"]) == 0
    assert main(["shard", "--data", str(data), "--format", "spades", "--split", "train", "--out", str(shards),
                 "--size", str(SIZE), "--crop", "full", "--dense", "--workers", "1"]) == 0
    batch = ClipLoader(str(shards))({k: np.array([v], dtype=object) for k, v in eval_clips(shards, 1)[0].items()})
    dense = batch["dense"][0, 0]
    # 160 x 80 scaled by 64 / 160 = 0.4 is 64 x 32, centred: rows 0-15 and 48-63 lie outside the frame.
    for rows in (dense[:15], dense[49:]):
        np.testing.assert_array_equal(rows, np.broadcast_to([128, 128, 128, 0], rows.shape))


def test_talon_params_counts_the_dense_head():
    cfg = load_config("pretrain_cpu", ["model.dense_head=true"])
    rows = {r["part"]: r for r in parameter_table(cfg, num_keypoints=8)}
    d = cfg.model.backbone.embed_dim
    assert rows["dense_head"]["trainable"] == d * 4 * SUB * SUB + 4 * SUB * SUB
    assert rows["total"]["total"] == sum(r["total"] for part, r in rows.items() if part != "total")


def test_the_head_puts_each_token_in_its_own_patch_cells():
    head = DenseHead(dim=3)
    with torch.no_grad():
        head.proj.weight.zero_()
        head.proj.bias.zero_()
        head.proj.weight[:, 0] = torch.arange(4 * SUB * SUB, dtype=torch.float32)
    tokens = torch.zeros(1, 1, 6, 3)
    tokens[0, 0, 4, 0] = 1.0  # patch (row 1, column 1) of a 2 x 3 grid
    with torch.no_grad():
        out = head(tokens, (2, 3))
    assert out.shape == (1, 1, 4, 2 * SUB, 3 * SUB)
    cells = out[0, 0, :, SUB:2 * SUB, SUB:2 * SUB]
    # The projection's outputs in (channel, row, column) order fill the patch's cells.
    np.testing.assert_array_equal(cells.numpy(), np.arange(4 * SUB * SUB).reshape(4, SUB, SUB))
    assert out.abs().sum() == cells.abs().sum()


def test_the_dense_loss_is_log1p_exp_of_the_margin_plus_one_minus_the_cosine():
    # Left half of every frame covered by a face seen head-on, right half background.
    normals = np.zeros((SIZE, SIZE, 3))
    normals[:, : SIZE // 2] = [0.0, 0.0, -1.0]
    coverage = np.zeros((SIZE, SIZE))
    coverage[:, : SIZE // 2] = 1.0
    encoded = torch.from_numpy(encode_dense(normals, coverage)).expand(2, 3, SIZE, SIZE, 4)
    h = w = SIZE // 4
    margin, angle = 3.0, math.radians(40)
    pred = torch.zeros(2, 3, 4, h, w)
    pred[:, :, 0] = math.sin(angle)
    pred[:, :, 2] = -math.cos(angle)  # 40 degrees from the labelled normal, at twice unit length
    pred[:, :, :3] *= 2.0
    pred[:, :, 3, :, : w // 2] = margin
    pred[:, :, 3, :, w // 2:] = -margin
    frames = torch.ones(2, 3, dtype=torch.bool)
    expected = math.log1p(math.exp(-margin)) + 1.0 - math.cos(angle)
    assert float(dense_loss(pred, encoded, frames, "normals")) == pytest.approx(expected, rel=1e-4)
    # Frames left out do not count: wrong predictions there change nothing.
    frames[1] = False
    pred[1] *= -1.0
    assert float(dense_loss(pred, encoded, frames, "normals")) == pytest.approx(expected, rel=1e-4)


def test_the_coordinates_loss_is_log1p_exp_of_the_margin_plus_the_l1_distance():
    # Left half of every frame covered by points at object coordinates v, right half background; the prediction
    # is off by 0.1 on each axis from the labels as stored (128 + 127 v rounded).
    v = np.array([0.2, -0.4, 0.1])
    coords = np.zeros((SIZE, SIZE, 3))
    coords[:, : SIZE // 2] = v
    coverage = np.zeros((SIZE, SIZE))
    coverage[:, : SIZE // 2] = 1.0
    encoded = torch.from_numpy(encode_dense(coords, coverage)).expand(2, 3, SIZE, SIZE, 4)
    stored = (np.rint(128 + 127 * v) - 128) / 127
    h = w = SIZE // 4
    margin = 3.0
    pred = torch.zeros(2, 3, 4, h, w)
    pred[:, :, :3] = torch.tensor(stored + [0.1, -0.1, 0.1], dtype=torch.float32)[:, None, None]
    pred[:, :, 3, :, : w // 2] = margin
    pred[:, :, 3, :, w // 2:] = -margin
    frames = torch.ones(2, 3, dtype=torch.bool)
    expected = math.log1p(math.exp(-margin)) + 0.3
    assert float(dense_loss(pred, encoded, frames, "coords")) == pytest.approx(expected, rel=1e-4)
    # As normals, the same prediction is a different loss: the kind decides the term.
    assert float(dense_loss(pred, encoded, frames, "normals")) != pytest.approx(expected, rel=1e-2)


def test_a_dense_kind_the_data_does_not_hold_is_one_clear_error(dense_data, tmp_path, capsys):
    check_dense_kind(dense_data, "normals")
    with pytest.raises(InputError, match=rf"{CARD}: its dense labels hold normals, loss.dense_kind asks for coords "
                                         r"\(generate the data with --dense-kind coords\)"):
        check_dense_kind(dense_data, "coords")
    with pytest.raises(ValueError, match="dense_kind: coords are object coordinates; they need dense_frame: body"):
        load_config("pretrain_cpu", ["model.dense_head=true", "loss.dense_kind=coords"])
    assert main(["synth", "--out", str(tmp_path / "data"), "--dense-kind", "coords", "--sequences", "3",
                 "--frames", "1", "--quiet"]) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and "dense_kind: describes the dense labels; it needs dense" in err
    assert not (tmp_path / "data").exists()
