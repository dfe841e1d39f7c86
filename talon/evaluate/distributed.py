"""Evaluation spread over Ray: one Ray Data block per sequence, model actors in `map_batches`.

Each actor loads the model once (resolving an MLflow URI into its node's cache) and runs
`talon.evaluate.job.predict_with` on whole sequences, the same function the in-process loop runs, so both give
the same predictions. A sequence stays on one actor (the `tracking` crop follows it in order); the results come
back as one row per frame and are regrouped by sequence. Images are read by the actors from `--data`, so on a
cluster it must be a path every node sees (the shared volume).
"""

from __future__ import annotations

from collections.abc import Iterable
from pathlib import Path
from typing import Any

import numpy as np
import ray
import torch

from talon.data.formats import read_dataset
from talon.data.formats.base import Dataset
from talon.evaluate.job import EvalJob, predict_with
from talon.evaluate.predict import PER_FRAME, SequencePrediction
from talon.inference import PoseEstimator
from talon.inference.source import ModelSource, resolve_model


class SequenceEvaluator:
    """Ray Data actor: `{"index": (B,)}` sequence indices -> one row per frame of those sequences."""

    def __init__(self, model: str, tracking_uri: str | None, data: str, fmt: str, split: str, crop: str,
                 overrides: dict[str, Any], threads: int, backend: str, online: bool) -> None:
        torch.set_num_threads(threads)
        source = resolve_model(model, tracking_uri, backend=backend)
        self.estimator = PoseEstimator.load(source.folder, backend, overrides, threads)
        self.dataset = read_dataset(Path(data), fmt, split)
        self.crop, self.online = crop, online

    def __call__(self, batch: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        preds = [predict_with(self.estimator, self.dataset, int(i), self.crop, self.online) for i in batch["index"]]
        out = {"index": np.concatenate([np.full(len(p.ok), int(i)) for i, p in zip(batch["index"], preds,
                                                                                   strict=True)]),
               "position": np.concatenate([np.arange(len(p.ok)) for p in preds])}
        for name in PER_FRAME:
            out[name] = np.concatenate([getattr(p, name) for p in preds])
        return out


def actor_model(job: EvalJob, source: ModelSource) -> str:
    """What the actors load: the registry version the driver resolved (an alias may move meanwhile), an
    absolute checkpoint folder, or the URI as given."""
    if source.version is not None:
        return f"models:/{source.name}/{source.version}"
    return str(Path(job.model).resolve()) if Path(job.model).is_dir() else job.model


def predict_on_ray(job: EvalJob, source: ModelSource, dataset: Dataset, tracking_uri: str, actors: int,
                   cpus_per_actor: float, online: bool = False) -> Iterable[SequencePrediction]:
    """Every sequence of `dataset` through `actors` model actors; predictions in dataset order. The actors
    reach the tracking store at `tracking_uri` (on a cluster: an `http://` server, not a node's SQLite file)."""
    n = len(dataset.sequences)
    ds = ray.data.from_items([{"index": i} for i in range(n)], override_num_blocks=n).map_batches(
        SequenceEvaluator, batch_size=1, batch_format="numpy",
        compute=ray.data.ActorPoolStrategy(size=max(1, min(actors, n))), num_cpus=cpus_per_actor,
        fn_constructor_kwargs={"model": actor_model(job, source),
                               "tracking_uri": tracking_uri, "data": str(Path(job.data).resolve()),
                               "fmt": job.format, "split": job.split, "crop": job.crop,
                               "overrides": dict(job.overrides), "threads": max(1, int(cpus_per_actor)),
                               "backend": job.backend, "online": online})
    rows: dict[int, list[dict[str, Any]]] = {}
    for row in ds.iter_rows():
        rows.setdefault(int(row["index"]), []).append(row)
    for i, sequence in enumerate(dataset.sequences):
        frames = sorted(rows.get(i, []), key=lambda r: int(r["position"]))
        if len(frames) != len(sequence.frames):
            raise RuntimeError(f"sequence {sequence.id}: {len(frames)} predictions for {len(sequence.frames)} frames")
        yield SequencePrediction(sequence=sequence.id, **{name: np.stack([np.asarray(r[name]) for r in frames])
                                                           for name in PER_FRAME})
