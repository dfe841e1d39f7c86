"""Each split of a dataset sharded once for a run's config (`talon.data.shards`), where every worker reads it:
the driver's first step (`talon.train.driver`), and the in-process runs' (`benchmarks/`, `research/gpu_pretrain.py`)."""

from __future__ import annotations

from pathlib import Path

from talon.cli.errors import InputError
from talon.config.schema import TalonConfig
from talon.data.dense import dense_suffix
from talon.data.formats import read_dataset
from talon.data.formats.base import CARD
from talon.data.shards import ShardSpec, shard_paths, write_shards
from talon.storage.location import is_remote, join


def shard_splits(cfg: TalonConfig, workdir: Path, data: Path, fmt: str, splits: tuple[str, ...] = ("train", "val"),
                 storage: str | None = None) -> dict[str, Path | str]:
    """Shard each split once (reused when the inputs match) under `workdir/shards/`, or under `<storage>/shards/`
    when the run's storage is an object store, so that workers on every node read the same shards."""
    spec = ShardSpec(size=cfg.data.image_size, crop=cfg.data.crop, margin=cfg.data.crop_margin,
                     dense=cfg.model.dense_head)
    if spec.dense:
        check_dense_kind(Path(data), cfg.loss.dense_kind)
    root = join(storage, "shards") if storage and is_remote(storage) else Path(workdir) / "shards"
    out = {}
    for split in splits:
        name = f"{Path(data).name}-{split}-{spec.crop}{spec.size}{dense_suffix(spec.dense, cfg.loss.dense_kind)}"
        folder = join(root, name) if isinstance(root, str) else root / name
        write_shards(read_dataset(data, fmt, split), folder, spec)
        shard_paths(folder, verify=True)  # a corrupt shard fails here, naming the file, not mid-training
        out[split] = folder
    return out


def check_dense_kind(data: Path, kind: str) -> None:
    """Dense labels of a dataset `talon synth` made must hold the vectors `loss.dense_kind` asks for (else an
    `InputError` naming its card); another dataset's cannot be told apart and are taken as they are."""
    from talon.data.synthetic.generator import generator_config  # the renderer (numba) loads here, when needed

    made = generator_config(data)
    if made is not None and made.dense_kind != kind:
        raise InputError(f"{data / CARD}: its dense labels hold {made.dense_kind}, loss.dense_kind asks for {kind} "
                         f"(generate the data with --dense-kind {kind})")
