"""Clip sampling (pure functions of seed and epoch), loading and the Ray Data stream."""

import dataclasses
import math
from collections import Counter

import numpy as np
import pytest
from scipy import ndimage

from talon.data.clips import Augment, ClipLoader, clip_dataset, eval_clips, partition, train_clips
from talon.data.formats import read_dataset
from talon.data.shards import ShardSpec, keypoint_model, read_manifest, write_shards
from talon.geometry.crop import CropTransform, denormalize, turn
from talon.geometry.rotations import quat_to_matrix
from talon.train.batch import batch_poses

T = 4


@pytest.fixture(scope="module")
def shards(tiny_dataset, tmp_path_factory):
    out = tmp_path_factory.mktemp("clip-shards") / "train"
    write_shards(read_dataset(tiny_dataset, "spades", "train"), out, ShardSpec(size=64, margin=0.15))
    return out


@pytest.fixture(scope="module")
def originals(tiny_dataset):
    ds = read_dataset(tiny_dataset, "spades", "train")
    return {(s.id, f.index): f for s in ds.sequences for f in s.frames}


def test_eval_clips_cover_every_frame_exactly_once(shards):
    clips = eval_clips(shards, T)
    files = {e["path"]: e["rows"] for e in read_manifest(shards)["files"]}
    counts = Counter((c["file"], f) for c in clips for f, n in zip(c["frames"], c["counted"], strict=True) if n)
    assert counts == Counter({(p, f): 1 for p, n in files.items() for f in range(n)})
    assert all(len(c["frames"]) == T for c in clips)


def test_eval_clips_when_a_sequence_is_shorter_than_the_clip(shards):
    clips = eval_clips(shards, 100)
    rows = read_manifest(shards)["files"][0]["rows"]
    assert sum(clips[0]["counted"]) == rows and clips[0]["frames"][-1] == rows - 1


def test_train_clips_are_seeded_per_epoch_with_constant_strides(shards):
    a, b = train_clips(shards, T, (1, 2, 3), 0, 0), train_clips(shards, T, (1, 2, 3), 0, 0)
    assert a == b
    assert a != train_clips(shards, T, (1, 2, 3), 0, 1)
    rows = {e["path"]: e["rows"] for e in read_manifest(shards)["files"]}
    strides = set()
    for c in a:
        steps = set(np.diff(c["frames"]).tolist())
        assert len(steps) == 1 and steps <= {1, 2, 3}
        strides |= steps
        assert 0 <= c["frames"][0] and c["frames"][-1] < rows[c["file"]]
    assert len(strides) > 1
    assert len(a) == sum(n // T for n in rows.values())


def test_partition_gives_equal_whole_batches():
    clips = [{"clip_id": i} for i in range(23)]
    parts = [partition(clips, r, 2, batch_size=4) for r in range(2)]
    assert [len(p) for p in parts] == [8, 8]
    assert not {c["clip_id"] for c in parts[0]} & {c["clip_id"] for c in parts[1]}
    assert sum(len(partition(clips, r, 3)) for r in range(3)) == 23


def test_loader_returns_the_frames_asked_for(shards, originals):
    clip = eval_clips(shards, T)[1]
    batch = ClipLoader(str(shards))({k: np.array([clip[k]], dtype=object) for k in clip})
    assert batch["image"].shape == (1, T, 64, 64, 3) and batch["image"].dtype == np.uint8
    for t in range(T):
        f = originals[(batch["sequence"][0, t], int(batch["frame"][0, t]))]
        np.testing.assert_allclose(batch["t"][0, t], f.t)
        crop = CropTransform.from_array(batch["crop"][0, t], 64)
        np.testing.assert_allclose(crop.inverse(denormalize(batch["keypoints"][0, t], 64)), f.keypoints_2d,
                                   atol=1e-3)


def test_augmented_keypoints_still_map_back_to_the_original_image(shards, originals):
    clip = train_clips(shards, T, (1, 2), 0, 0)[0]
    loader = ClipLoader(str(shards), augment=Augment(), seed=0)
    batch = loader({k: np.array([clip[k]], dtype=object) for k in clip})
    plain = ClipLoader(str(shards))({k: np.array([clip[k]], dtype=object) for k in clip})
    assert not np.array_equal(batch["image"], plain["image"])
    ratio = batch["crop"][0, :, 0] / plain["crop"][0, :, 0]
    np.testing.assert_allclose(ratio, ratio[0])  # one jitter for the whole clip
    assert 1.0 <= ratio[0] <= 1.0 / (1 - Augment().jitter_scale)  # a zoom inside the stored crop
    for t in range(T):
        f = originals[(batch["sequence"][0, t], int(batch["frame"][0, t]))]
        crop = CropTransform.from_array(batch["crop"][0, t], 64)
        unturned = turn(denormalize(batch["keypoints"][0, t], 64), -batch["rotation"][0, t], 64)
        np.testing.assert_allclose(crop.inverse(unturned), f.keypoints_2d, atol=1e-3)


STILL = Augment(jitter_scale=0.0, jitter_shift=0.0, rotate_deg=0.0, gain=0.0, noise=0.0)


def _load(shards, clip: dict, augment: Augment) -> dict[str, np.ndarray]:
    return ClipLoader(str(shards), augment=augment, seed=0)({k: np.array([clip[k]], dtype=object) for k in clip})


def test_a_turned_clip_turns_its_pixels_and_keypoints_together(shards):
    """Against scipy's own rotation of the unturned crop, and the turn written out: offsets from the crop
    centre `(S - 1) / 2` go to `[[cos, -sin], [sin, cos]] d` in pixel axes (x right, y down)."""
    clip = train_clips(shards, T, (1, 2), 0, 0)[0]
    plain = _load(shards, clip, STILL)
    batch = _load(shards, clip, dataclasses.replace(STILL, rotate_deg=180.0))
    angle = float(batch["rotation"][0, 0])
    assert np.all(batch["rotation"][0] == angle) and 0.05 < abs(angle) <= math.pi  # one turn per clip
    centre = (64 - 1) / 2
    r = np.array([[math.cos(angle), -math.sin(angle)], [math.sin(angle), math.cos(angle)]])
    inside = np.hypot(*np.indices((64, 64)) - centre) < 28  # pixels whose turned source lies in the crop
    for t in range(T):
        before, after = denormalize(plain["keypoints"][0, t], 64), denormalize(batch["keypoints"][0, t], 64)
        np.testing.assert_allclose(after, (before - centre) @ r.T + centre, atol=1e-4)  # float32 labels
        assert np.all((after >= -0.5) & (after <= 63.5))  # no keypoint turned out of the crop
        # ndimage.rotate's angle turns the (row, col) array anticlockwise as displayed: ours is clockwise.
        expected = ndimage.rotate(plain["image"][0, t].astype(np.float64), -math.degrees(angle), reshape=False,
                                  order=1, mode="constant", cval=0.0)
        diff = np.abs(batch["image"][0, t].astype(np.float64) - expected)[inside]
        assert diff.mean() < 1.0, diff.mean()
        wrong_way = ndimage.rotate(plain["image"][0, t].astype(np.float64), math.degrees(angle), reshape=False,
                                   order=1, mode="constant", cval=0.0)
        assert np.abs(batch["image"][0, t] - wrong_way)[inside].mean() > 5 * diff.mean() + 1.0


def test_turns_stay_within_their_limit_and_differ_between_clips(shards):
    turned = dataclasses.replace(STILL, rotate_deg=10.0)
    angles = [float(_load(shards, c, turned)["rotation"][0, 0]) for c in train_clips(shards, T, (1, 2), 0, 0)]
    assert len(set(angles)) == len(angles) > 1
    assert max(abs(a) for a in angles) <= math.radians(10.0)
    assert not any(_load(shards, c, STILL)["rotation"].any() for c in train_clips(shards, T, (1, 2), 0, 0)[:2])


def test_poses_from_a_turned_clips_true_keypoints_are_its_true_poses(shards):
    """`batch_poses` undoes the turn before PnP: the ground-truth keypoints of a turned, jittered clip give
    back the ground-truth pose."""
    clip = train_clips(shards, T, (1, 2), 0, 0)[1]
    batch = _load(shards, clip, Augment(rotate_deg=180.0))
    assert batch["rotation"][0, 0] != 0
    points = keypoint_model(read_manifest(shards)).points
    poses = batch_poses(batch["keypoints"], np.ones(batch["keypoints"].shape[:3]), batch, points, 64)
    for t, pose in enumerate(poses[0]):
        assert pose.ok
        cos = (np.trace(quat_to_matrix(pose.q).T @ quat_to_matrix(batch["q"][0, t])) - 1) / 2
        assert math.degrees(math.acos(min(1.0, cos))) < 0.1
        np.testing.assert_allclose(pose.t, batch["t"][0, t], rtol=1e-3)


@pytest.mark.integration
@pytest.mark.parametrize("actors", [1, 2])
def test_ray_data_stream_equals_the_loader_whatever_the_loader_actors(ray_head, shards, actors):
    clips = eval_clips(shards, T)
    stream = clip_dataset(shards, clips, concurrency=actors, clips_per_task=1)
    got = list(stream.iter_batches(batch_size=2, batch_format="numpy", prefetch_batches=3))
    direct = ClipLoader(str(shards))({k: np.array([c[k] for c in clips], dtype=object) for k in clips[0]})
    images = np.concatenate([b["image"] for b in got])
    np.testing.assert_array_equal(images, direct["image"])
    np.testing.assert_array_equal(np.concatenate([b["clip_id"] for b in got]), [c["clip_id"] for c in clips])


def test_stream_joins_clips_of_sequence_ids_of_different_widths(ray_head, tiny_dataset, tmp_path):
    # A thousand sequences name themselves seq_000 ... seq_999, seq_1000: blocks whose ids differ in width
    # must still concatenate into one batch.
    import dataclasses

    ds = read_dataset(tiny_dataset, "spades", "train")
    names = ["s1", "a-much-longer-sequence-id", "seq_1000"]
    ds = dataclasses.replace(ds, sequences=tuple(dataclasses.replace(s, id=n)
                                                 for s, n in zip(ds.sequences, names, strict=False)))
    out = tmp_path / "ids"
    write_shards(ds, out, ShardSpec(size=32, margin=0.15))
    clips = eval_clips(out, T)
    batches = list(clip_dataset(out, clips, clips_per_task=1).iter_batches(batch_size=len(clips), batch_format="numpy"))
    assert len(batches) == 1
    assert {str(s) for s in batches[0]["sequence"][:, 0]} == set(names[:len(ds.sequences)])


def test_blocks_hold_about_16_mib_of_clip_pixels(tmp_path):
    # 16 MiB / (T * S * S * 3 bytes): 170 clips of 2 frames at 128 px, 2 clips of 8 frames at 512 px, never 0.
    from talon.data.clips import clips_per_block
    from talon.storage.files import atomic_write_json

    for size, frames, expected in ((128, 2, 170), (512, 8, 2), (2048, 8, 1)):
        folder = tmp_path / f"s{size}"
        atomic_write_json(folder / "manifest.json", {"version": 2, "size": size, "files": []})
        assert clips_per_block(folder, frames) == expected
