"""`generate`: render every sequence (in parallel over sequences) and write a complete dataset atomically.

The dataset is built in a temporary folder beside `<out>` (`talon.storage.files.staged_output`) and renamed to `<out>`
only once every image and label file and, last, `dataset_card.json` are written, so a crash never leaves a
folder that looks complete; an existing `<out>` is replaced only when it is an earlier dataset of `talon synth`.
The same config gives byte-identical files whatever the number of workers.
"""

from __future__ import annotations

import multiprocessing
import os
import warnings
from collections.abc import Iterator
from concurrent.futures import ProcessPoolExecutor, as_completed
from contextlib import contextmanager
from pathlib import Path

import cv2
import numpy as np
from tqdm import tqdm

from talon.cli.errors import InputError
from talon.config.settings import validated
from talon.data.dense import dense_path, write_dense
from talon.data.formats.base import CARD, read_json
from talon.data.synthetic.config import SynthConfig
from talon.data.synthetic.layouts import (
    SPLITS,
    SequenceLabels,
    image_path,
    sequence_id,
    write_layout,
)
from talon.data.synthetic.render import dense_labels
from talon.data.synthetic.sequence import SPLIT_STREAM, SequenceRenderer, keypoint_craft
from talon.geometry.metrics import DEPTH_BINS, depth_bin_edges
from talon.storage.files import atomic_write_json, staged_output

GENERATOR_VERSION = "1.0"
COMMAND = "talon synth"  # the writer named in the output folder's ledger (talon.storage.files.LEDGER)
THREAD_VARIABLES = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")


def assign_splits(sequences: int, seed: int, fractions: tuple[float, float, float]) -> dict[str, list[str]]:
    """Split sequence ids into train / val / test by `fractions`, at least one each when `sequences >= 3`
    (two sequences: train and val; one: train). The assignment is a seeded permutation, sorted per split."""
    if sequences >= 3:
        n_val = max(1, round(sequences * fractions[1]))
        n_test = max(1, round(sequences * fractions[2]))
        while n_val + n_test > sequences - 1:  # keep at least one training sequence
            n_val, n_test = (n_val - 1, n_test) if n_val >= n_test else (n_val, n_test - 1)
    else:
        n_val, n_test = sequences - 1, 0
    order = np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(SPLIT_STREAM,))).permutation(sequences)
    n_train = sequences - n_val - n_test
    parts = (order[:n_train], order[n_train:n_train + n_val], order[n_train + n_val:])
    return {split: [sequence_id(int(i)) for i in sorted(part)] for split, part in zip(SPLITS, parts, strict=True)}


@contextmanager
def _single_threaded_children() -> Iterator[None]:
    """Spawned workers inherit the environment and read these at import: one BLAS thread each, since the
    processes already fill the cores (spinning BLAS threads of two workers on two cores halved throughput)."""
    saved = {k: os.environ.get(k) for k in THREAD_VARIABLES}
    os.environ.update(dict.fromkeys(THREAD_VARIABLES, "1"))
    try:
        yield
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def _init_worker() -> None:
    cv2.setNumThreads(1)  # one process per core already; OpenCV's own threads would only contend


def render_sequence_to(cfg: SynthConfig, index: int, split: str, root: Path) -> SequenceLabels:
    """Render sequence `index`, write its JPEGs under `root` in `cfg.format`'s layout, return its labels."""
    renderer = SequenceRenderer(cfg, index)
    seq = sequence_id(index)
    R, t, q, vis = [], [], [], []
    for frame in renderer:
        ok, jpeg = cv2.imencode(".jpg", frame.image, [cv2.IMWRITE_JPEG_QUALITY, cfg.jpeg_quality])
        if not ok:
            raise RuntimeError(f"{seq} frame {frame.index}: JPEG encoding failed")
        # Plain writes: the whole dataset is built in a temporary folder and renamed into place when complete.
        path = image_path(root, cfg.format, split, seq, frame.index)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_bytes(jpeg.tobytes())
        if cfg.dense:
            write_dense(dense_path(path), dense_labels(frame.layer, cfg.dense_kind, renderer.craft, frame.R, frame.t,
                                                       renderer.camera))
        R.append(frame.R)
        t.append(frame.t)
        q.append(frame.q)
        vis.append(frame.visibility)
    return SequenceLabels(sequence=seq, R=np.array(R), t=np.array(t), q=np.array(q), visibility=np.array(vis),
                          summary={"split": split, **renderer.summary()})


def _bins(depth: np.ndarray) -> dict[str, list[float]]:
    """A split's near / medium / far depth ranges (m), as the evaluation of that split bins its frames."""
    edges = depth_bin_edges(depth)
    return {name: edges[i:i + 2].tolist() for i, name in enumerate(DEPTH_BINS)}


def _card(cfg: SynthConfig, splits: dict[str, list[str]], labels: dict[str, SequenceLabels]) -> dict:
    craft = keypoint_craft(cfg)
    frames_in = {s: sum(len(labels[q].t) for q in splits[s]) for s in SPLITS}
    hard = [k for lab in labels.values() for k in lab.summary["hard_frames"].values()]
    visible = np.concatenate([lab.visibility for lab in labels.values()])
    return {
        "generator": "talon.data.synthetic", "version": GENERATOR_VERSION, "format": cfg.format, "seed": cfg.seed,
        "config": cfg.to_dict(), "camera": cfg.camera.to_json(),
        "keypoints": {"names": list(craft.names), "count": len(craft.names)}, "diameter_m": craft.diameter,
        "range_m": [cfg.range_min * craft.diameter, cfg.range_max * craft.diameter],
        "depth_bins_m": {s: _bins(np.concatenate([labels[q].t[:, 2] for q in splits[s]])) for s in SPLITS
                         if splits[s]},
        "splits": splits,
        "counts": {"sequences": cfg.sequences, "frames": cfg.sequences * cfg.frames,
                   "per_split": {s: {"sequences": len(splits[s]), "frames": frames_in[s]} for s in SPLITS},
                   "hard_frames": {"glare": hard.count("glare"), "eclipse": hard.count("eclipse")},
                   "visible_keypoint_fraction": float(visible.mean())},
        "sequences": {seq: labels[seq].summary for seq in sorted(labels)},
    }


def generate_dataset(out_dir: str | Path, cfg: SynthConfig, workers: int = 2, progress: bool = True,
                     overwrite: bool = False) -> Path:
    """Write the dataset described by `cfg` to `out_dir` and return its path.

    workers: processes rendering sequences in parallel (1 renders in this process). An existing non-empty
    `out_dir` raises `InputError` unless `overwrite` and it holds only an earlier dataset of `talon synth`
    (`talon.storage.files.check_output`); it is replaced only once the new dataset is complete.
    """
    if not isinstance(workers, int) or isinstance(workers, bool) or workers <= 0:
        raise InputError(f"workers: must be a positive integer, got {workers!r}")
    out = Path(out_dir)
    craft = keypoint_craft(cfg)  # first: a bad mesh or keypoint file fails before anything is written
    with staged_output(out, COMMAND, overwrite=overwrite) as partial:
        splits = assign_splits(cfg.sequences, cfg.seed, cfg.split_fractions)
        empty = [split for split in SPLITS if not splits[split]]
        if empty:
            warnings.warn(f"{out}: {cfg.sequences} sequence(s) leave the {' and '.join(empty)} split(s) empty; "
                          "3 or more give every split a sequence", stacklevel=2)
        split_of = {seq: split for split, seqs in splits.items() for seq in seqs}
        jobs = [(cfg, i, split_of[sequence_id(i)], partial) for i in range(cfg.sequences)]
        labels: dict[str, SequenceLabels] = {}
        with tqdm(total=cfg.sequences, unit="seq", desc=f"synth {out.name}", disable=not progress) as bar:
            if workers == 1 or cfg.sequences == 1:
                for job in jobs:
                    lab = render_sequence_to(*job)
                    labels[lab.sequence] = lab
                    bar.update()
            else:
                # spawn, not fork: a forked child inherits OpenCV's thread pool in an undefined state.
                # The pool is shut down with its queued sequences cancelled: on a stop (SIGTERM, Ctrl-C) or a failed
                # sequence, `with ProcessPoolExecutor` would first render every queued sequence.
                ctx = multiprocessing.get_context("spawn")
                with _single_threaded_children():
                    pool = ProcessPoolExecutor(min(workers, cfg.sequences), mp_context=ctx, initializer=_init_worker)
                    try:
                        for fut in as_completed([pool.submit(render_sequence_to, *job) for job in jobs]):
                            lab = fut.result()
                            labels[lab.sequence] = lab
                            bar.update()
                    finally:
                        pool.shutdown(cancel_futures=True)
        write_layout(partial, cfg.format, cfg.camera, craft, splits, labels)
        # Last: the card marks a complete dataset.
        atomic_write_json(partial / CARD, _card(cfg, splits, labels))
    return out


def generator_config(root: Path) -> SynthConfig | None:
    """The config `talon synth` made the dataset at `root` with (its card's), or None for a dataset it did not
    make; a card that does not validate raises `InputError` naming it."""
    card = Path(root) / CARD
    if not card.is_file():
        return None
    return validated(SynthConfig, read_json(card)["config"], source=str(card))


def generate(out_dir: str | Path, format: str | SynthConfig = "spades", sequences: int | None = None,
             frames: int | None = None, seed: int | None = None, width: int | None = None, height: int | None = None,
             *, workers: int = 2, progress: bool = True, overwrite: bool = False, **params: object) -> Path:
    """Generate a synthetic dataset at `out_dir` and return its path.

    `format` is a layout name (`spark`, `spades`, `bop`) or a whole `SynthConfig`; the other arguments and any
    `SynthConfig` field given in `params` (e.g. `focal=1000.0`, `hard_rate=0.2`) override it. Unset arguments
    keep `SynthConfig`'s defaults (20 sequences x 100 frames, seed 0, 1280 x 720). Bad values raise ValueError
    naming the parameter; see `generate_dataset` for `workers`, `progress` and `overwrite`.
    """
    base = format if isinstance(format, SynthConfig) else SynthConfig(format=format)
    given = {k: v for k, v in {"sequences": sequences, "frames": frames, "seed": seed, "width": width,
                               "height": height}.items() if v is not None}
    cfg = base.replace(**given, **params)
    return generate_dataset(out_dir, cfg, workers=workers, progress=progress, overwrite=overwrite)
