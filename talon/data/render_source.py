"""Training clips rendered on the fly (`data.source: render`): training data without end.

Every training clip is a new random sequence of the target, drawn as `talon synth` draws its sequences (the
training dataset's own generator config, read from its `dataset_card.json`: camera, target, ranges, motion,
lighting, backgrounds, hard frames and noise), rendered directly at crop resolution
(`talon.data.synthetic.crop_render`). Validation and test stay the dataset's fixed pre-rendered shard splits.

Which clips: the loop's clip references of each epoch (`talon.data.clips.train_clips` over the training shards),
so an epoch has as many clips and steps as on the shards and each clip keeps its stride and frame indices
(into a sequence of the config's `frames`). Clip `clip_id` of epoch `e` renders sequence `(e << 32) | clip_id`
(`render_index`) of the generator config with seed `dataset seed + 1 + train.seed`: a new sequence for every
clip of the run (no two clips alike), none of them a sequence of the dataset (whose seed differs), and the same
stream for the same seed. Crop mode, margin and size are the training shards' (their manifest).

Why a Ray Data source rather than an in-process generator: the loop reads `Dataset.iter_batches`; a dataset of
clip references mapped by `RenderLoader` actors keeps that interface (the loop switches in one place), renders
in another process while the model trains (prefetched, bounded memory), and keeps the clip order (so a rank's
batches are reproducible), exactly as the shard stream does.

`RenderLoader` is `ClipLoader` with its `_rows` rendered instead of read: the same label columns, with the
shard schema's dtypes (`talon.data.shards.schema`), so augmentation, normalisation and batching are the
shards' own code and a clip has exactly their keys, dtypes, shapes and conventions. Shards that carry dense
labels (`talon shard` of a `--dense` dataset, for `model.dense_head`) get them rendered too
(`CropRenderer.dense`).
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from talon.cli.errors import InputError
from talon.data.clips import Augment, ClipLoader, clip_dataset
from talon.data.formats.base import CARD
from talon.data.shards import ShardError, keypoint_model, read_manifest, schema
from talon.data.synthetic.config import SynthConfig
from talon.data.synthetic.crop_render import CropRenderer
from talon.data.synthetic.generator import generator_config
from talon.data.synthetic.sequence import keypoint_craft

EPOCH_SHIFT = 32  # bits of a render index below the epoch: clip ids of one epoch stay below 2**32
ID_PREFIX = "render_"
ID_DIGITS = 20  # an epoch of up to 2**31 fits (2**63 < 10**20)
PIXELS = ("sequence", "image", "dense")  # shard columns that are not labels


def render_index(epoch: int, clip_id: int) -> int:
    """The sequence rendered for clip `clip_id` of epoch `epoch`: distinct for every (epoch, clip)."""
    if not 0 <= clip_id < 1 << EPOCH_SHIFT or epoch < 0:
        raise ValueError(f"clip {clip_id} of epoch {epoch}: needs 0 <= clip_id < 2**{EPOCH_SHIFT}, epoch >= 0")
    return epoch << EPOCH_SHIFT | clip_id


def render_sequence_id(index: int) -> str:
    """The `sequence` label of rendered sequence `index` (fixed width: Ray Data concatenates the ids' arrays)."""
    return f"{ID_PREFIX}{index:0{ID_DIGITS}d}"


def render_config(train_dir: Path | str, train_seed: int) -> SynthConfig:
    """The generator config the training shards' dataset was made with, reseeded for training: seed
    `dataset seed + 1 + train_seed`. A dataset not made by `talon synth`, or whose keypoint model is not the
    config's target's, raises `InputError` naming it."""
    manifest = read_manifest(train_dir)
    card = Path(manifest["source"]) / CARD
    cfg = generator_config(Path(manifest["source"]))
    if cfg is None:
        raise InputError(f"{card}: not found; data.source=render renders the target of a dataset made by "
                         "`talon synth` (its dataset card holds the generator config)")
    shards, target = keypoint_model(manifest).points, keypoint_craft(cfg).keypoints
    if shards.shape != target.shape or not np.allclose(shards, target, atol=1e-9):
        raise InputError(f"{card}: its generator config's target has other keypoints than the shards at "
                         f"{train_dir}; data.source=render would label frames of another model")
    return cfg.replace(seed=cfg.seed + 1 + train_seed)


def rendered_clips(clips: list[dict]) -> list[dict]:
    """The clip references `clips` with each `file` the sequence it renders: `render_index` of its `epoch`
    (0 where it has none) and `clip_id`."""
    return [{**c, "file": render_sequence_id(render_index(c.get("epoch", 0), c["clip_id"]))} for c in clips]


class RenderLoader(ClipLoader):
    """Ray Data `map_batches` callable: render clip references (`file` a `render_sequence_id`) -> pixels and
    labels, `(n, T, ...)` arrays, exactly as `ClipLoader` gives them from the shards at `folder`."""

    def __init__(self, folder: str, synth: SynthConfig, augment: Augment | None = None, seed: int = 0) -> None:
        super().__init__(folder, augment, seed)  # the training shards' size
        manifest = read_manifest(folder)
        self.synth, self.crop, self.margin = synth, manifest["crop"], manifest["margin"]
        self.id_dtype = f"U{len(render_sequence_id(0))}"
        self.types = schema(len(manifest["keypoints"]["names"]))

    def _rows(self, file: str, frames: list[int]) -> dict[str, np.ndarray]:
        index = int(file.removeprefix(ID_PREFIX))
        renderer = CropRenderer(self.synth, index, frames, self.size, self.crop, self.margin)
        rendered = {i: renderer.frame(i) for i in renderer.frames}
        camera = renderer.camera
        labels = {
            "frame": frames,
            "crop": [renderer.labels[i].crop.to_array() for i in frames],
            "q": [rendered[i].q for i in frames],
            "t": [rendered[i].t for i in frames],
            "K": [camera.K.ravel()] * len(frames),
            "dist": [camera.dist] * len(frames),
            "image_size": [[camera.width, camera.height]] * len(frames),
            "keypoints": [renderer.labels[i].keypoints.ravel() for i in frames],
            "visibility": [rendered[i].visibility for i in frames],
        }
        cols = {name: np.asarray(labels[name], dtype=_numpy_dtype(self.types.field(name).type))
                for name in self.types.names if name not in PIXELS}
        cols["image"] = np.stack([cv2.cvtColor(rendered[i].image, cv2.COLOR_BGR2RGB) for i in frames])  # (T, S, S, 3)
        if self.dense:
            cols["dense"] = np.stack([renderer.dense(rendered[i]) for i in frames])  # (T, S, S, 4)
        cols["sequence"] = np.full(len(frames), file, dtype=self.id_dtype)
        cols["rotation"] = np.zeros(len(frames))  # radians, as `ClipLoader._rows`: the augmentation sets it
        return cols


def _numpy_dtype(arrow_type) -> np.dtype:
    """The numpy dtype of a shard column's values (a fixed-size list's items)."""
    values = getattr(arrow_type, "value_type", arrow_type)
    return np.dtype(values.to_pandas_dtype())


def render_dataset(folder: Path | str, clips: list[dict], synth: SynthConfig, augment: Augment | None = None,
                   seed: int = 0, concurrency: int = 1):
    """A Ray Data stream of rendered clips in order, for the clip references `clips` (`talon.data.clips`:
    `clip_id`, `frames`, `counted`, `epoch`) of the training shards at `folder`: `clip_dataset`'s stream with
    every clip a new sequence (`render_index`) of `synth` (`render_config`)."""
    if not clips:
        raise ShardError(f"{folder}: no training clips to render")
    return clip_dataset(folder, rendered_clips(clips), augment=augment, seed=seed, concurrency=concurrency,
                        loader=RenderLoader, loader_kwargs={"synth": synth})
