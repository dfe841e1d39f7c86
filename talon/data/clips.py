"""Clips of `T` frames of one sequence, read from shards and streamed by Ray Data.

Sampling is a pure function of `(seed, epoch)`: training draws a stride from `train_strides` and a start for
every clip, new clips every epoch, about `frames / T` clips per sequence; evaluation cuts consecutive windows
that cover every frame exactly once (`counted` marks the frames a window owns; the last window of a sequence
is shifted back to end on its last frame and only counts the frames no earlier window had).

Why each rank builds its own stream instead of `streaming_split`: a resumed run must see exactly the clips an
uninterrupted one would, and DDP needs every rank to take the same number of steps. Ray Data's split hands
blocks to whichever consumer asks first, so neither holds; `partition` gives each rank a fixed, equal share
and Ray Data still does the reading, decoding and prefetching with bounded memory.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pyarrow.parquet as pq

from talon.config.schema import DataConfig
from talon.data.dense import BACKGROUND, CHANNELS, turn_dense
from talon.data.shards import ROW_GROUP, ShardError, decode_images, label_column, read_manifest
from talon.geometry.crop import CropTransform, normalize, square_crop, turn, turn_matrix
from talon.storage.location import join, open_location

BLOCK_BYTES = 16 * 2**20  # pixels per Ray Data block of the clip stream (`clips_per_block`)
TURN_DRAWS = 8  # angles drawn for a clip before it is left unturned (`ClipLoader._angle`)

@dataclass(frozen=True)
class Augment:
    """Training-time crop jitter (inside the shard's margin), in-plane turn and photometric changes."""

    jitter_scale: float = DataConfig.model_fields["jitter_scale"].default
    jitter_shift: float = DataConfig.model_fields["jitter_shift"].default
    rotate_deg: float = DataConfig.model_fields["rotate_deg"].default
    gain: float = 0.2
    noise: float = 3.0

    @classmethod
    def of(cls, data: DataConfig) -> Augment:
        """The augmentation `data` asks for (its jitter and turn; the photometric changes' defaults)."""
        return cls(jitter_scale=data.jitter_scale, jitter_shift=data.jitter_shift, rotate_deg=data.rotate_deg)


def _rng(*key: int) -> np.random.Generator:
    return np.random.default_rng(np.random.SeedSequence([abs(int(k)) for k in key]))


def train_clips(folder: Path | str, clip_len: int, strides: tuple[int, ...], seed: int, epoch: int) -> list[dict]:
    """This epoch's training clips (shuffled); each `{clip_id, file, frames, counted}`."""
    manifest = read_manifest(folder)
    rng = _rng(seed, epoch, 1)
    clips = []
    for entry in manifest["files"]:
        n = entry["rows"]
        for _ in range(max(1, n // clip_len)):
            usable = [s for s in strides if (clip_len - 1) * s < n] or [max(1, (n - 1) // max(1, clip_len - 1))]
            stride = int(rng.choice(usable))
            span = (clip_len - 1) * stride
            start = int(rng.integers(0, max(1, n - span)))
            frames = [min(start + i * stride, n - 1) for i in range(clip_len)]
            clips.append({"file": entry["path"], "frames": frames, "counted": [True] * clip_len})
    order = rng.permutation(len(clips))
    return [{"clip_id": i, **clips[j]} for i, j in enumerate(order)]


def clip_windows(n: int, clip_len: int) -> list[tuple[list[int], list[bool]]]:
    """Consecutive windows `(frames, counted)` of `clip_len` indices into `n` frames, covering each frame exactly
    once in `counted`. The last window is shifted back to end on frame `n - 1` and counts only the frames no
    earlier window had; with `n < clip_len` the one window repeats the last frame (repeats are not counted)."""
    if n < 1 or clip_len < 1:
        raise ValueError(f"clip_windows: need n >= 1 and clip_len >= 1, got n={n}, clip_len={clip_len}")
    windows = []
    for start in range(0, n, clip_len):
        first = max(0, min(start, n - clip_len))
        frames = [min(first + i, n - 1) for i in range(clip_len)]
        counted = [start <= f and (i == 0 or f != frames[i - 1]) for i, f in enumerate(frames)]
        windows.append((frames, counted))
    return windows


def eval_clips(folder: Path | str, clip_len: int) -> list[dict]:
    """Consecutive windows covering every frame of every sequence exactly once (in `counted`)."""
    clips = []
    for entry in read_manifest(folder)["files"]:
        for frames, counted in clip_windows(entry["rows"], clip_len):
            clips.append({"clip_id": len(clips), "file": entry["path"], "frames": frames, "counted": counted})
    return clips


def partition(clips: list[dict], rank: int, world: int, batch_size: int | None = None) -> list[dict]:
    """Rank `rank`'s share. With `batch_size` (training) every rank gets the same whole number of batches,
    dropping the remainder; without it (evaluation) shares may differ by one clip and nothing is dropped."""
    if batch_size is None:
        return clips[rank::world]
    per_rank = len(clips) // world // batch_size * batch_size
    if per_rank == 0:
        raise ShardError(f"{len(clips)} clips cannot give {world} workers a batch of {batch_size} each")
    return clips[rank * per_rank:(rank + 1) * per_rank]


def pad_to_batches(clips: list[dict], batch_size: int) -> list[dict]:
    """Repeat the last clip, counting none of its frames, until the list fills whole batches (evaluation
    streams then stay aligned to epochs)."""
    missing = -len(clips) % batch_size
    if not clips or not missing:
        return clips
    filler = {**clips[-1], "counted": [False] * len(clips[-1]["counted"])}
    return clips + [filler] * missing


def epochs_of(clips_by_epoch: dict[int, list[dict]]) -> list[dict]:
    """One stream for several epochs: each clip tagged with its epoch (augmentation is seeded by it)."""
    return [{**c, "epoch": e} for e, clips in sorted(clips_by_epoch.items()) for c in clips]


def references(clips: list[dict]) -> list[dict]:
    """The fields of each clip that a `ClipLoader` reads (`epoch` 0 where a clip has none: no `epochs_of`)."""
    return [{"clip_id": c["clip_id"], "file": c["file"], "frames": c["frames"], "counted": c["counted"],
             "epoch": c.get("epoch", 0)} for c in clips]


class ClipLoader:
    """Ray Data `map_batches` callable: clip references -> pixels and labels, `(n, T, ...)` arrays."""

    def __init__(self, folder: str, augment: Augment | None = None, seed: int = 0) -> None:
        # One OpenCV thread: a loader actor owns half a CPU beside the training workers, which own the cores; OpenCV's
        # default pool (every core) would oversubscribe them.
        cv2.setNumThreads(1)
        self.folder = folder  # a path or an object-store URI
        manifest = read_manifest(self.folder)
        self.size = manifest["size"]
        self.dense = bool(manifest.get("dense", False))
        # One string width for every batch: Ray Data cannot concatenate blocks whose sequence-id tensors differ
        # in width (`seq_999` next to `seq_1000`). A shard's file name holds its sequence id, so it bounds it.
        self.id_dtype = f"U{max(len(entry['path']) for entry in manifest['files'])}"
        self.augment = augment
        self.seed = seed

    def _rows(self, file: str, frames: list[int]) -> dict[str, np.ndarray]:
        path = join(self.folder, file)
        try:
            fs, where = open_location(path)
            pf = pq.ParquetFile(fs.open_input_file(where))
            groups = sorted({f // ROW_GROUP for f in frames})
            table = pf.read_row_groups(groups)
        except (OSError, ValueError) as err:
            raise ShardError(f"{path}: cannot read shard: {err}") from err
        take = [groups.index(f // ROW_GROUP) * ROW_GROUP + f % ROW_GROUP for f in frames]
        table = table.take(take)
        cols = {name: label_column(table, name) for name in
                ("frame", "crop", "q", "t", "K", "dist", "image_size", "keypoints", "visibility")}
        cols["image"] = decode_images(table, self.size, path)
        if self.dense:
            cols["dense"] = decode_images(table, self.size, path, column="dense", channels=CHANNELS)
        cols["sequence"] = table.column("sequence").to_numpy().astype(self.id_dtype)
        cols["rotation"] = np.zeros(len(frames))  # radians; the augmentation's turn of the crop (`_augment`)
        return cols

    def _angle(self, keypoints: np.ndarray, rng: np.random.Generator) -> float:
        """The clip's turn, radians: `U(-rotate_deg, rotate_deg)`, drawn again while it would turn one of the
        clip's keypoints `(T, K, 2)` (crop pixels) out of the crop, and 0 after `TURN_DRAWS` such draws."""
        limit = np.radians(self.augment.rotate_deg)
        if not limit:
            return 0.0
        for _ in range(TURN_DRAWS):
            angle = float(rng.uniform(-limit, limit))
            turned = turn(keypoints, angle, self.size)
            if np.all((turned >= -0.5) & (turned <= self.size - 0.5)):
                return angle
        return 0.0

    def _augment(self, rows: dict[str, np.ndarray], rng: np.random.Generator) -> None:
        """One jitter, one turn and one exposure change for the whole clip (a detector's box drifts slowly; a
        box jumping every frame would make the keypoint trajectories non-physical), in place. The jittered box
        always lies inside the stored crop: it zooms in by up to `jitter_scale` and shifts by up to
        `jitter_shift` of S within the slack that leaves, so no black border appears that evaluation crops
        never have. The turn (`rotate_deg`, about the crop centre, `turn_matrix`) keeps every keypoint in the
        crop and fills the corners it uncovers with black, as space around a spacecraft mostly is. `crop` stays
        the unturned crop and `rotation` records the angle: `crop.inverse(turn(u, -rotation))` maps a turned
        crop pixel `u` back to the original image."""
        a, S = self.augment, self.size
        side = S * (1 - rng.uniform(0, a.jitter_scale))
        slack = (S - side) / 2
        center = np.full(2, (S - 1) / 2) + np.clip(rng.uniform(-a.jitter_shift, a.jitter_shift, 2) * S, -slack, slack)
        jitter = square_crop(center, side, S)
        jittered = jitter.forward(rows["keypoints"].reshape(len(rows["frame"]), -1, 2))  # (T, K, 2)
        angle = self._angle(jittered, rng)
        warp = turn_matrix(angle, S) @ jitter.matrix  # (2, 3): stored crop -> turned, jittered crop
        images, dense = [], []
        for i in range(len(rows["frame"])):
            images.append(cv2.warpAffine(rows["image"][i], warp, (S, S), flags=cv2.INTER_LINEAR,
                                         borderMode=cv2.BORDER_CONSTANT, borderValue=0))
            if "dense" in rows:
                dense.append(turn_dense(cv2.warpAffine(rows["dense"][i], warp, (S, S), flags=cv2.INTER_LINEAR,
                                                       borderMode=cv2.BORDER_CONSTANT, borderValue=BACKGROUND),
                                        angle))
            crop = CropTransform.from_array(rows["crop"][i], S)
            rows["crop"][i] = [crop.scale * jitter.scale, *(jitter.forward(np.asarray(crop.offset)))]
            rows["keypoints"][i] = turn(jittered[i], angle, S).ravel()
        rows["rotation"][:] = angle
        gain = np.float32(1 + rng.uniform(-a.gain, a.gain))
        noise = rng.standard_normal(rows["image"].shape, dtype=np.float32) * np.float32(a.noise)
        rows["image"] = np.clip(np.stack(images).astype(np.float32) * gain + noise, 0, 255).astype(np.uint8)
        if dense:
            rows["dense"] = np.stack(dense)

    def load(self, clips: list[dict]) -> dict[str, np.ndarray]:
        """`clips` (as `clip_dataset` takes them) loaded as one batch in this process, without Ray Data."""
        refs = references(clips)
        return self({key: [r[key] for r in refs] for key in refs[0]})

    def __call__(self, batch: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        out: dict[str, list] = {}
        epochs = batch.get("epoch", np.zeros(len(batch["clip_id"]), int))
        for clip_id, file, frames, counted, epoch in zip(batch["clip_id"], batch["file"], batch["frames"],
                                                         batch["counted"], epochs, strict=True):
            rows = self._rows(str(file), [int(f) for f in frames])
            if self.augment is not None:
                self._augment(rows, _rng(self.seed, int(epoch), 2, int(clip_id)))
            k = rows["visibility"].shape[1]
            rows["keypoints"] = normalize(rows["keypoints"].reshape(-1, k, 2), self.size).astype(np.float32)
            rows["counted"] = np.asarray(counted, bool)
            rows["clip_id"] = np.asarray(clip_id)
            for key, value in rows.items():
                out.setdefault(key, []).append(value)
        return {key: np.stack(values) for key, values in out.items()}


def clips_per_block(folder: Path | str, clip_len: int) -> int:
    """Clips per Ray Data block: about `BLOCK_BYTES` of pixels (2 clips of 8 frames at 512 px, 170 of 2 frames
    at 128 px). Ray Data pays a fixed cost per block on the consuming side (metadata, stats, object refs): with
    a few clips per block, a fast model at small crops spends nearly all its time waiting on that bookkeeping."""
    manifest = read_manifest(folder)
    size, channels = manifest["size"], 3 + CHANNELS * bool(manifest.get("dense", False))
    return max(1, BLOCK_BYTES // (clip_len * size * size * channels))


def clip_dataset(folder: Path | str, clips: list[dict], augment: Augment | None = None, seed: int = 0,
                 concurrency: int = 1, clips_per_task: int | None = None, loader: type[ClipLoader] = ClipLoader,
                 loader_kwargs: dict[str, Any] | None = None):
    """A Ray Data stream of loaded clips, in order (so a rank's batches are reproducible). `clips` may span
    several epochs (`epochs_of`): one stream for a whole run saves the pipeline start-up at every epoch.
    `clips_per_task` defaults to `clips_per_block`. `loader` (a `ClipLoader`, built with `loader_kwargs` besides
    the folder, augmentation and seed) turns each batch of clip references into clips."""
    import ray.data

    if clips_per_task is None:
        clips_per_task = clips_per_block(folder, len(clips[0]["frames"])) if clips else 1

    ctx = ray.data.DataContext.get_current()
    ctx.execution_options.preserve_order = True
    ctx.enable_progress_bars = False  # one line per epoch from the loop is the progress report
    items = references(clips)
    return ray.data.from_items(items, override_num_blocks=max(1, len(items) // clips_per_task)).map_batches(
        loader, fn_constructor_kwargs={"folder": str(folder), "augment": augment, "seed": seed,
                                       **(loader_kwargs or {})},
        batch_size=clips_per_task, batch_format="numpy", compute=ray.data.ActorPoolStrategy(size=concurrency),
        num_cpus=0.5)
