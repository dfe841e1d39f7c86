"""One evaluation: a model on a dataset split -> per-frame CSV, summary, plots in `--out`, and an MLflow run.

The camera of every sequence comes from the evaluated dataset (zero-shot cross-domain evaluation needs nothing
else), the keypoint model must be the one the model was trained with (its heads predict those points; another
one is an error that says so). The output folder is built under a temporary name and renamed, so a crash leaves
either the previous evaluation or the new one, never half of one; a folder that is not an earlier evaluation is
never replaced. The MLflow run is nested under the training run when the model's run is in this store
(`talon.training_run_id` tag either way), otherwise it goes to the `talon-eval` experiment.
"""

from __future__ import annotations

import hashlib
import json
import shutil
import uuid
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from talon.data.formats import read_dataset
from talon.data.formats.base import Dataset, KeypointModel
from talon.errors import InputError
from talon.evaluate import CROP_MODES
from talon.evaluate.plots import all_plots
from talon.evaluate.predict import CropSpec, ModelKeypoints, SequencePrediction, mark_unreadable, predict_sequence
from talon.evaluate.results import HEADLINE, finite, frame_table, summary, write_csv, write_predictions, write_summary
from talon.geometry.metrics import DEPTH_BINS
from talon.inference import PoseEstimator
from talon.io import replace_dir
from talon.model_source import ModelSource, resolve_model
from talon.tracking import (
    Store,
    end_run,
    ensure_experiment,
    git_commit,
    log_artifact,
    log_metrics,
    log_params,
    new_run,
    run_experiment,
)

KEYPOINT_TOLERANCE_M = 1e-6
EVAL_EXPERIMENT = "talon-eval"


class EvaluationError(InputError):
    """An evaluation that cannot run as asked (mismatched keypoint model, an output folder not ours, ...)."""


@dataclass(frozen=True)
class EvalJob:
    """What to evaluate and where results go; `tracking_uri` None means the work folder's store."""

    model: str
    data: Path
    format: str
    split: str
    crop: str = "gt"
    out: Path | None = None
    workdir: Path = Path("work")
    overrides: dict[str, Any] = field(default_factory=dict)
    mlflow: bool = True
    backend: str = "torch"

    def __post_init__(self) -> None:
        if self.crop not in CROP_MODES:
            raise EvaluationError(f"--crop {self.crop!r}: expected one of {', '.join(CROP_MODES)}")


@dataclass(frozen=True)
class EvalResult:
    """Where the files went, the summary written to `summary.json`, and the MLflow run (None with no run)."""

    out: Path
    summary: dict
    run_id: str | None


def check_keypoints(trained: KeypointModel, dataset: Dataset, model: str) -> None:
    """The dataset's keypoint model must be the trained one (same count, same points within 1 micrometre)."""
    data = dataset.keypoints
    where = f"{dataset.format}:{dataset.root}"
    if len(data.points) != len(trained.points):
        raise EvaluationError(f"keypoint model mismatch: {where} has {len(data.points)} keypoints, the model "
                              f"{model} was trained with {len(trained.points)}; its heads predict those points")
    gap = float(np.max(np.abs(data.points - trained.points)))
    if gap > KEYPOINT_TOLERANCE_M:
        raise EvaluationError(f"keypoint model mismatch: the keypoints of {where} differ from those the model "
                              f"{model} was trained with by up to {gap:.4g} m; its heads predict the trained points")


def predict_with(estimator: PoseEstimator, dataset: Dataset, index: int, crop: str) -> SequencePrediction:
    """One sequence through the model (the unit both the local loop and the Ray actors run)."""
    sequence = dataset.sequences[index]
    source = ModelKeypoints(estimator, sequence)
    prediction = predict_sequence(sequence, source, CropSpec.of(estimator.cfg.data), estimator.cfg.data.clip_len,
                                  estimator.keypoints.points, crop)
    return mark_unreadable(prediction, source.unreadable)


def predict_local(estimator: PoseEstimator, dataset: Dataset, crop: str) -> Iterable[SequencePrediction]:
    """Every sequence in this process, with a progress bar."""
    bar = tqdm(range(len(dataset.sequences)), desc="evaluate", unit="seq")
    for i in bar:
        pred = predict_with(estimator, dataset, i, crop)
        bar.set_postfix_str(f"{pred.sequence}: {int(pred.ok.sum())}/{len(pred.ok)} poses")
        yield pred


def _default_out(job: EvalJob, source: ModelSource, dataset: Dataset) -> Path:
    """`<workdir>/evaluations/<model>-<key>_<data>_<split>_<crop>`; the key tells apart models whose folders
    share a name (every `runs:/<id>/checkpoint` is called `checkpoint`)."""
    key = hashlib.sha256(f"{source.uri}|{source.version}|{source.run_id}|{source.folder}".encode()).hexdigest()[:8]
    model = source.name + (f"-v{source.version}" if source.version else "") + f"-{key}"
    return Path(job.workdir) / "evaluations" / f"{model}_{Path(dataset.root).name}_{job.split}_{job.crop}"


def _is_evaluation(folder: Path) -> bool:
    try:
        saved = json.loads((folder / "summary.json").read_text())
    except (OSError, ValueError):
        return False
    return isinstance(saved, dict) and {"crop", "per_sequence", "frames"} <= saved.keys()


def _check_out(out: Path) -> None:
    if out.exists() and (not out.is_dir() or (any(out.iterdir()) and not _is_evaluation(out))):
        raise EvaluationError(f"--out {out}: exists and is not an earlier evaluation (no evaluation summary.json); "
                              "refusing to replace it")


def run_evaluation(job: EvalJob, predict: Callable[[ModelSource, Dataset], Iterable[SequencePrediction]]
                   ) -> EvalResult:
    """Resolve the model, check the data, get predictions from `predict(source, dataset)`, write and log."""
    store = Store.for_workdir(job.workdir)
    source = resolve_model(job.model, store.tracking_uri, backend=job.backend)
    dataset = read_dataset(job.data, job.format, job.split)
    cfg, keypoints = source.card(job.overrides)
    check_keypoints(keypoints, dataset, job.model)
    spec = CropSpec.of(cfg.data)
    out = Path(job.out) if job.out else _default_out(job, source, dataset)
    _check_out(out)
    predictions = {p.sequence: p for p in predict(source, dataset)}
    table = frame_table(dataset, predictions)
    info = {"model": job.model, "model_version": source.version, "training_run_id": source.run_id,
            "data": str(Path(job.data).resolve()), "format": job.format, "split": job.split, "crop": job.crop,
            "crop_effective": "full frames (model trained on full frames)" if spec.full_frames else job.crop,
            "backend": job.backend}
    result = finite(summary(table, dataset.keypoints.diameter, info))
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.parent / f".{out.name}.{uuid.uuid4().hex}.partial"
    tmp.mkdir()  # mode from the umask, like any new folder (mkdtemp's would be private)
    try:
        write_csv(table, tmp / "per_frame.csv")
        write_predictions(table, tmp / "predictions.npz")
        write_summary(result, tmp)
        all_plots(table, dataset, tmp / "plots")
        replace_dir(tmp, out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    run_id = log_evaluation(store, job, source, dataset, result, out) if job.mlflow else None
    return EvalResult(out=out, summary=result, run_id=run_id)


def eval_metrics(result: Mapping[str, Any], split: str) -> dict[str, float]:
    """The MLflow metrics of an evaluation: `<split>/<metric>` (means, medians, ADD-0.1d by range, failures)."""
    keys = [*HEADLINE, *(f"{k}_median" for k in HEADLINE), "E_t", "ADD", "ADD_0.1d",
            *(f"ADD_0.1d_{b}" for b in DEPTH_BINS), "failures", "frames"]
    return {f"{split}/{k}": float(result[k]) for k in keys if result.get(k) is not None}


def log_evaluation(store: Store, job: EvalJob, source: ModelSource, dataset: Dataset, result: Mapping[str, Any],
                   out: Path) -> str:
    """An MLflow run holding the summary metrics and every output file; linked to the training run."""
    parent_experiment = run_experiment(store, source.run_id) if source.run_id else None
    experiment_id = parent_experiment or ensure_experiment(store, EVAL_EXPERIMENT)
    tags = {"talon.kind": "evaluation", "talon.training_run_id": source.run_id or "unknown",
            "talon.model_uri": job.model, "dataset": f"{job.format}:{Path(job.data).resolve()}",
            "git_commit": git_commit()}
    if parent_experiment:
        tags["mlflow.parentRunId"] = str(source.run_id)
    run_id = new_run(store, experiment_id, f"eval/{Path(dataset.root).name}/{job.split}/{job.crop}", tags)
    log_params(store, run_id, {"model": job.model, "model_version": source.version, "data": result["data"],
                               "format": job.format, "split": job.split, "crop": job.crop,
                               "backend": job.backend, "frames": result["frames"], "sequences": result["sequences"]})
    try:
        log_metrics(store, run_id, eval_metrics(result, job.split), step=0)
        log_artifact(store, run_id, out, "evaluation")
    except BaseException:
        end_run(store, run_id, "FAILED")
        raise
    end_run(store, run_id)
    return run_id
