"""Shards: pixels and labels round-trip, keypoints map back through the inverse crop, corruption is named."""

import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest

from talon.data.formats import read_dataset
from talon.data.shards import (
    ShardError,
    ShardSpec,
    decode_images,
    keypoint_model,
    read_manifest,
    read_shard,
    shard_paths,
    write_shards,
)
from talon.data.synthetic import SynthConfig, generate
from talon.geometry.crop import CropTransform, crop_from_bbox


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    root = tmp_path_factory.mktemp("shard-src") / "spades"
    generate(root, SynthConfig(format="spades", sequences=3, frames=5, width=320, height=180, seed=5))
    return read_dataset(root, "spades", "train")


@pytest.fixture(scope="module")
def shards(dataset, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("shards") / "train"
    write_shards(dataset, out, ShardSpec(size=64, crop="bbox", margin=0.15), workers=2)
    return out


def test_pixels_and_labels_round_trip(dataset, shards):
    manifest = read_manifest(shards)
    assert manifest["frames"] == dataset.num_frames and manifest["size"] == 64
    assert keypoint_model(manifest).names == dataset.keypoints.names
    paths = shard_paths(shards, verify=True)
    assert len(paths) == len(dataset.sequences)
    for seq, path in zip(dataset.sequences, paths, strict=True):
        table = read_shard(path)
        images = decode_images(table, 64)
        for f, row, img in zip(seq.frames, table.to_pylist(), images, strict=True):
            assert (row["sequence"], row["frame"]) == (seq.id, f.index)
            np.testing.assert_allclose(row["q"], f.q)
            np.testing.assert_allclose(row["t"], f.t)
            assert row["visibility"] == f.visibility.tolist()
            expected = crop_from_bbox(f.bbox, 64, 0.15)
            ref = cv2.cvtColor(expected.warp(cv2.imread(str(f.image))), cv2.COLOR_BGR2RGB)
            np.testing.assert_array_equal(img, ref)


def test_columns_are_read_in_bulk_as_to_pylist_would_read_them(shards):
    """`decode_images` views the Arrow buffer (no copy), also of a sliced, re-chunked table, and refuses a row of the
    wrong length; `label_column` gives writable arrays equal to the Python lists'."""
    import pyarrow as pa

    from talon.data.shards import label_column

    table = read_shard(shard_paths(shards)[0])
    tail = pa.concat_tables([table.slice(1, 2), table.slice(3)])  # an offset into a chunk, and two chunks
    for part in (table, tail):
        images = decode_images(part, 64)
        joined = b"".join(part.column("image").to_pylist())
        np.testing.assert_array_equal(images, np.frombuffer(joined, np.uint8).reshape(-1, 64, 64, 3))
        for name in ("frame", "crop", "keypoints", "visibility"):
            column = label_column(part, name)
            np.testing.assert_array_equal(column, np.asarray(part.column(name).to_pylist()))
            assert column.flags.writeable, name
    assert not decode_images(table, 64).flags.owndata  # a view of Arrow's memory
    short = table.set_column(table.schema.get_field_index("image"), "image",
                             pa.array([b"\0" * 10] + table.column("image").to_pylist()[1:], pa.binary()))
    with pytest.raises(ShardError, match=r"rows \[0\]: image bytes are not 64x64x3"):
        decode_images(short, 64)


def test_keypoints_map_back_onto_the_original_image(dataset, shards):
    table = read_shard(shard_paths(shards)[0])
    for f, row in zip(dataset.sequences[0].frames, table.to_pylist(), strict=True):
        crop = CropTransform.from_array(np.array(row["crop"]), 64)
        back = crop.inverse(np.array(row["keypoints"]).reshape(-1, 2))
        np.testing.assert_allclose(back, f.keypoints_2d, atol=1e-9)


def test_rerun_reuses_and_other_inputs_are_refused(dataset, shards):
    before = {p: p.stat().st_mtime_ns for p in shard_paths(shards)}
    write_shards(dataset, shards, ShardSpec(size=64, crop="bbox", margin=0.15))
    assert {p: p.stat().st_mtime_ns for p in shard_paths(shards)} == before
    with pytest.raises(ShardError, match="manifest key differs"):
        write_shards(dataset, shards, ShardSpec(size=32, crop="full"))


def test_truncated_shard_is_named(shards, tmp_path):
    victim = tmp_path / "broken.parquet"
    data = shard_paths(shards)[0].read_bytes()
    victim.write_bytes(data[: len(data) // 2])
    with pytest.raises(ShardError, match=rf"{victim}: cannot read shard"):
        read_shard(victim)


def test_checksum_catches_a_flipped_byte(shards, tmp_path):
    copy = tmp_path / "copy"
    shutil.copytree(shards, copy)
    first = shard_paths(copy)[0]
    data = bytearray(first.read_bytes())
    data[len(data) // 2] ^= 0xFF
    first.write_bytes(bytes(data))
    with pytest.raises(ShardError, match=rf"{first}: checksum mismatch"):
        shard_paths(copy, verify=True)


def test_bad_spec_is_rejected():
    with pytest.raises(ShardError, match="crop 'tight'"):
        ShardSpec(crop="tight")
    with pytest.raises(ShardError, match="size 100"):
        ShardSpec(size=100)


def _flip_marker(jpeg: bytes, marker: bytes = b"\xff\xda") -> bytes:
    """One bit flipped in the start-of-scan marker."""
    pos = jpeg.index(marker) + 1
    return jpeg[:pos] + bytes([jpeg[pos] ^ 0x10]) + jpeg[pos + 1:]


@pytest.mark.parametrize(("damage", "decodes_in_opencv", "message"), [
    (lambda b: b[:2000], True, r"truncated or corrupt: image file is truncated"),
    (_flip_marker, False, r"not an image"),
])
def test_a_truncated_or_bit_flipped_frame_is_named_not_sharded(dataset, tmp_path, damage, decodes_in_opencv,
                                                                 message):
    """OpenCV decodes a truncated JPEG with a libjpeg warning into a half-grey frame; the reader refuses it. A
    flipped marker bit is refused too. (A flip inside the Huffman tables or the entropy-coded data decodes to
    wrong pixels in every libjpeg front end, without an error: JPEG has no checksum to catch it.)"""
    root = tmp_path / "copy"
    shutil.copytree(dataset.root, root)
    copy = read_dataset(root, "spades", "train")
    frame = copy.sequences[0].frames[2].image
    frame.write_bytes(damage(frame.read_bytes()))
    assert (cv2.imread(str(frame)) is not None) == decodes_in_opencv
    with pytest.raises(ValueError, match=rf"{frame}: cannot decode image \({message}"):
        write_shards(copy, tmp_path / "shards", ShardSpec(size=64, crop="bbox", margin=0.15), workers=1)
    assert not (tmp_path / "shards").exists()


def test_shards_in_an_s3_bucket_read_as_the_local_ones_and_corruption_is_named(dataset, shards, s3):
    """`talon shard --out s3://...` against the session's S3 server (moto): the same rows as the local shards,
    through the clip loader too; a rerun reuses them; a damaged object is named by its URI."""
    import boto3

    from talon.cli.main import main
    from talon.data.clips import ClipLoader

    uri = s3.uri("shards", "train")
    assert main(["shard", "--data", str(dataset.root), "--format", "spades", "--split", "train", "--out", uri,
                 "--size", "64", "--crop", "bbox", "--margin", "0.15"]) == 0
    assert read_manifest(uri)["key"] == read_manifest(shards)["key"]
    remote, local = shard_paths(uri, verify=True), shard_paths(shards)
    assert remote == [f"{uri}/{p.name}" for p in local]
    for there, here in zip(remote, local, strict=True):
        assert read_shard(there).equals(read_shard(here))
    batch = {"clip_id": np.array([0]), "file": np.array([local[0].name]), "frames": np.array([[0, 2, 4]]),
             "counted": np.array([[True, True, True]])}
    for key, value in ClipLoader(str(shards))(batch).items():
        np.testing.assert_array_equal(ClipLoader(uri)(batch)[key], value, err_msg=key)

    client = boto3.client("s3")
    manifest_key = "shards/train/manifest.json"
    stamp = client.head_object(Bucket=s3.bucket, Key=manifest_key)["ETag"]
    write_shards(dataset, uri, ShardSpec(size=64, crop="bbox", margin=0.15))
    assert client.head_object(Bucket=s3.bucket, Key=manifest_key)["ETag"] == stamp
    with pytest.raises(ShardError, match="manifest key differs"):
        write_shards(dataset, uri, ShardSpec(size=96, crop="bbox", margin=0.15))
    victim = f"shards/train/{local[0].name}"
    body = client.get_object(Bucket=s3.bucket, Key=victim)["Body"].read()
    client.put_object(Bucket=s3.bucket, Key=victim, Body=body[: len(body) // 2])
    with pytest.raises(ShardError, match=rf"{uri}/{local[0].name}: checksum mismatch"):
        shard_paths(uri, verify=True)
