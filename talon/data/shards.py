"""Pre-decoded clip shards: every image decoded once, cropped, resized to `S x S` and stored as raw RGB bytes in
Parquet beside its crop transform and labels, one file per sequence, with a manifest.

Why raw pixels: training reads each frame many times (new clips every epoch); decoding a 1280 x 720 JPEG and
warping it costs far more than reading `S * S * 3` bytes, so that work happens here, once, on both cores.

Jitter: shards store the crop at the configured margin; training-time jitter (`talon.data.clips.Augment`) is
an affine re-warp inside the stored crop (zoom in by up to `jitter_scale`, shift within the slack), so it
never samples outside the stored pixels; the margin keeps the spacecraft in view after the zoom. Jittering from
the full frame instead would need the 1280 x 720 image at training time, which is what shards exist to avoid.

Atomicity: the shard folder is built under a temporary name and renamed into place; a finished folder holds a
`manifest.json` whose `key` hashes the inputs, so a rerun with the same inputs reuses it. The shard folder may
also be an object-store URI (`s3://bucket/shards/...`, `talon.storage.location`): the shards are built locally, then
uploaded with the manifest last, so a reader who finds the manifest finds every file it lists.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import tempfile
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.fs as pafs
import pyarrow.parquet as pq
from tqdm import tqdm

from talon.cli.errors import InputError
from talon.data.dense import BACKGROUND, dense_path, read_dense, require_dense
from talon.data.formats.base import Dataset, KeypointModel, Sequence, read_image_rgb
from talon.geometry.crop import CropTransform, crop_from_bbox, full_frame_crop
from talon.storage.files import atomic_write_json, check_output, file_sha256
from talon.storage.location import check_remote_output, is_remote, join, open_location, read_bytes, upload_folder

MANIFEST = "manifest.json"
COMMAND = "talon shard"
SHARD_VERSION = 2
# One frame per row group, pixels uncompressed: a clip reads exactly its T frames (strides of up to 16 would
# otherwise decompress whole groups of neighbours), and raw pixels barely compress anyway.
ROW_GROUP = 1


class ShardError(InputError):
    """A shard file or manifest that is missing, corrupt or does not match what was asked for."""


def schema(num_keypoints: int, dense: bool = False) -> pa.Schema:
    k = num_keypoints
    extra = [("dense", pa.binary())] if dense else []  # S * S * 4 bytes, `talon.data.dense`'s encoding
    return pa.schema([
        ("sequence", pa.string()),
        ("frame", pa.int32()),
        ("image", pa.binary()),  # S * S * 3 bytes, RGB, row-major
        ("crop", pa.list_(pa.float64(), 3)),  # scale, offset_x, offset_y: original -> crop pixels
        ("q", pa.list_(pa.float64(), 4)),  # xyzw, body -> camera
        ("t", pa.list_(pa.float64(), 3)),  # metres
        ("K", pa.list_(pa.float64(), 9)),  # original camera, row-major
        ("dist", pa.list_(pa.float64(), 5)),
        ("image_size", pa.list_(pa.int32(), 2)),  # original width, height
        ("keypoints", pa.list_(pa.float64(), 2 * k)),  # crop pixels, (u, v) per keypoint
        ("visibility", pa.list_(pa.bool_(), k)),
        *extra,
    ])


@dataclass(frozen=True)
class ShardSpec:
    size: int = 512
    crop: str = "bbox"
    margin: float = 0.15
    dense: bool = False  # carry each frame's dense labels (`<frame>.dense.png`), cropped like the image

    def __post_init__(self) -> None:
        if self.crop not in CROPS:
            raise ShardError(f"crop {self.crop!r}: not one of {list(CROPS)}")
        if self.size < 16 or self.size % 16:
            raise ShardError(f"size {self.size}: must be a positive multiple of 16")


CROPS = {
    "bbox": lambda frame, cam, spec: crop_from_bbox(frame.bbox, spec.size, spec.margin),
    "full": lambda frame, cam, spec: full_frame_crop(cam.width, cam.height, spec.size),
}


def _sequence_table(seq: Sequence, spec: ShardSpec, k: int) -> pa.Table:
    cam = seq.camera
    rows: dict[str, list] = {name: [] for name in schema(k, spec.dense).names}
    for f in seq.frames:
        crop: CropTransform = CROPS[spec.crop](f, cam, spec)
        rgb = crop.warp(read_image_rgb(f.image, cam))
        if spec.dense:
            dense = read_dense(dense_path(f.image), cam.width, cam.height)
            rows["dense"].append(crop.warp(dense, fill=BACKGROUND).tobytes())
        rows["sequence"].append(seq.id)
        rows["frame"].append(f.index)
        rows["image"].append(rgb.tobytes())
        rows["crop"].append(crop.to_array().tolist())
        rows["q"].append(f.q.tolist())
        rows["t"].append(f.t.tolist())
        rows["K"].append(cam.K.ravel().tolist())
        rows["dist"].append(cam.dist.tolist())
        rows["image_size"].append([cam.width, cam.height])
        rows["keypoints"].append(crop.forward(f.keypoints_2d).ravel().tolist())
        rows["visibility"].append(f.visibility.tolist())
    return pa.table(rows, schema=schema(k, spec.dense))


def _write_sequence(args: tuple[Sequence, ShardSpec, int, Path]) -> tuple[str, int, str]:
    seq, spec, k, path = args
    table = _sequence_table(seq, spec, k)
    pq.write_table(table, path, row_group_size=ROW_GROUP, compression={name: "none" if name == "image" else "zstd"
                                                                         for name in table.column_names})
    return path.name, table.num_rows, file_sha256(path)


def input_key(ds: Dataset, spec: ShardSpec) -> str:
    """Hash of everything the shards depend on: labels, image paths and sizes, camera, keypoints, spec."""
    h = hashlib.sha256(json.dumps([SHARD_VERSION, spec.size, spec.crop, spec.margin, ds.keypoints.to_json(),
                                   *(["dense"] if spec.dense else [])]).encode())
    for seq in ds.sequences:
        h.update(json.dumps([seq.id, seq.camera.to_json()]).encode())
        for f in seq.frames:
            h.update(f"{f.image}:{f.image.stat().st_size}:{f.q.tolist()}:{f.t.tolist()}".encode())
            if spec.dense:
                h.update(f":{require_dense(dense_path(f.image)).stat().st_size}".encode())
    return h.hexdigest()


def write_shards(ds: Dataset, out: Path | str, spec: ShardSpec, workers: int = 2) -> dict:
    """Shard a dataset split into `out` (one Parquet file per sequence; a folder or an object-store URI);
    returns the manifest."""
    key = input_key(ds, spec)
    if is_remote(str(out)):
        return _write_remote(ds, str(out), spec, key, workers)
    out = Path(out)
    if (out / MANIFEST).is_file():
        manifest = read_manifest(out)
        if manifest["key"] == key:
            return manifest
        raise ShardError(f"{out}: holds shards of other inputs (manifest key differs); choose another --out")
    check_output(out, COMMAND)  # no manifest: only an empty folder is taken, nothing of anyone's is replaced
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(dir=out.parent, prefix=f".{out.name}."))
    manifest = _build(ds, spec, key, tmp, workers)
    try:
        os.replace(tmp, out)
    except OSError:
        # Another process (a concurrent sweep trial) finished the same shards first: keep its copy.
        shutil.rmtree(tmp, ignore_errors=True)
        if (out / MANIFEST).is_file() and read_manifest(out)["key"] == key:
            return read_manifest(out)
        raise
    return manifest


def _write_remote(ds: Dataset, out: str, spec: ShardSpec, key: str, workers: int) -> dict:
    """Reuse the shards at the URI `out` when its manifest matches; else build them locally and upload them."""
    try:
        manifest = read_manifest(out)
    except ShardError:
        manifest = None
    if manifest is not None:
        if manifest["key"] == key:
            return manifest
        raise ShardError(f"{out}: holds shards of other inputs (manifest key differs); choose another --out")
    check_remote_output(out, COMMAND)
    with tempfile.TemporaryDirectory(prefix="talon-shards-") as tmp:
        manifest = _build(ds, spec, key, Path(tmp) / "shards", workers)
        upload_folder(Path(tmp) / "shards", out, last=MANIFEST)
    return manifest


def _build(ds: Dataset, spec: ShardSpec, key: str, tmp: Path, workers: int) -> dict:
    """Write every sequence's shard and the manifest into the temporary folder `tmp`."""
    try:
        tmp.mkdir(parents=True, exist_ok=True)
        k = len(ds.keypoints.names)
        jobs = [(seq, spec, k, tmp / f"{i:05d}-{seq.id}.parquet") for i, seq in enumerate(ds.sequences)]
        with ProcessPoolExecutor(max_workers=max(1, workers)) as pool:
            files = list(tqdm(pool.map(_write_sequence, jobs), total=len(jobs), desc=f"shard {ds.split}",
                              unit="seq"))
        manifest = {
            "version": SHARD_VERSION,
            "key": key,
            "source": str(ds.root),
            "format": ds.format,
            "split": ds.split,
            "crop": spec.crop,
            "margin": spec.margin,
            "size": spec.size,
            "dense": spec.dense,
            "keypoints": ds.keypoints.to_json(),
            "sequences": len(ds.sequences),
            "frames": sum(n for _, n, _ in files),
            "files": [{"path": name, "rows": n, "sha256": digest} for name, n, digest in files],
        }
        atomic_write_json(tmp / MANIFEST, manifest)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return manifest


def read_manifest(folder: Path | str) -> dict:
    """The manifest of a shard folder or URI; a missing or malformed one raises `ShardError` naming it."""
    path = join(folder, MANIFEST)
    try:
        manifest = json.loads(read_bytes(path))
    except FileNotFoundError as err:
        raise ShardError(f"{path}: shard manifest (run `talon shard` first) not found") from err
    except json.JSONDecodeError as err:
        raise ShardError(f"{path}: shard manifest is not valid JSON: {err}") from err
    if manifest.get("version") != SHARD_VERSION:
        raise ShardError(f"{path}: shard version {manifest.get('version')} is not {SHARD_VERSION}; reshard")
    return manifest


def keypoint_model(manifest: dict) -> KeypointModel:
    kp = manifest["keypoints"]
    return KeypointModel(points=np.asarray(kp["keypoints_3d"]), names=tuple(kp["names"]), diameter=kp["diameter"])


def shard_paths(folder: Path | str, verify: bool = False) -> list[Path | str]:
    """The shard files of a folder (as paths) or a URI (as URIs) in manifest order; `verify` checks each
    file's checksum."""
    fs, root = open_location(folder)
    remote = is_remote(str(folder))
    paths: list[Path | str] = []
    for entry in read_manifest(folder)["files"]:
        where = join(folder, entry["path"]) if remote else Path(folder) / entry["path"]
        inside = f"{root}/{entry['path']}"
        if fs.get_file_info(inside).type != pafs.FileType.File:
            raise ShardError(f"{where}: shard listed in the manifest is missing")
        if verify:
            with fs.open_input_stream(inside) as stream:
                if hashlib.file_digest(stream, "sha256").hexdigest() != entry["sha256"]:
                    raise ShardError(f"{where}: checksum mismatch (corrupt or truncated shard)")
        paths.append(where)
    return paths


def read_shard(path: Path | str) -> pa.Table:
    """One shard (a path or a URI) as an Arrow table; a corrupt or truncated file raises `ShardError` naming
    it."""
    try:
        fs, where = open_location(path)
        return pq.read_table(where, filesystem=fs)
    except (pa.ArrowInvalid, OSError) as err:
        raise ShardError(f"{path}: cannot read shard: {err}") from err


def decode_images(table: pa.Table, size: int, source: Path | str = "<table>", column: str = "image",
                  channels: int = 3) -> np.ndarray:
    """A pixel column of shard rows read from `source` as `(N, S, S, channels)` uint8: `image` RGB, or `dense`
    with `channels=CHANNELS` (`talon.data.dense`). A read-only view of the column's Arrow data buffer (no copy, no
    Python bytes per row): every row must hold exactly `S * S * channels` bytes, and none may be null."""
    blobs = table.column(column).combine_chunks()  # one chunk: its rows lie back to back in one data buffer
    width = size * size * channels
    if not len(blobs):
        return np.zeros((0, size, size, channels), np.uint8)
    _, offsets, data = blobs.buffers()
    offsets = np.frombuffer(offsets, np.int64 if pa.types.is_large_binary(blobs.type) else np.int32)
    offsets = offsets[blobs.offset:blobs.offset + len(blobs) + 1]  # (N + 1,): row i is bytes offsets[i]:offsets[i+1]
    bad = np.flatnonzero((np.diff(offsets) != width) | np.asarray(blobs.is_null()))
    if bad.size:
        raise ShardError(f"{source}: rows {bad[:5].tolist()}: {column} bytes are not {size}x{size}x{channels}")
    pixels = np.frombuffer(data, np.uint8)[offsets[0]:offsets[-1]]
    return pixels.reshape(len(blobs), size, size, channels)


def label_column(table: pa.Table, name: str) -> np.ndarray:
    """A scalar or fixed-size-list column of shard rows as a writable array, `(N,)` or `(N, width)` (`crop`,
    `keypoints`, ...), converted by Arrow in bulk: no Python object per value."""
    col = table.column(name).combine_chunks()
    values = col.flatten() if pa.types.is_fixed_size_list(col.type) else col  # flatten: the array's own rows only
    out = values.to_numpy(zero_copy_only=False).copy()  # copied: the augmentation edits labels in place
    return out.reshape(len(col), col.type.list_size) if pa.types.is_fixed_size_list(col.type) else out
