"""One evaluation: a model on a dataset split -> per-frame CSV, summary, plots in `--out`, and an MLflow run.

The camera of every sequence comes from the evaluated dataset (zero-shot cross-domain evaluation needs nothing
else), the keypoint model must be the one the model was trained with (its heads predict those points; another
one is an error that says so). The output folder is built under a temporary name and renamed, so a crash leaves
either the previous evaluation or the new one, never half of one; a folder holding anything but an earlier
evaluation is never replaced (`talon.storage.files.check_output`). The MLflow run is nested under the training run when
the model's run is in this store (`talon.training_run_id` tag either way), otherwise it goes to the `talon-eval`
experiment.
"""

from __future__ import annotations

import hashlib
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from talon.cli.errors import InputError
from talon.data.formats import read_dataset
from talon.data.formats.base import Dataset, KeypointModel
from talon.evaluate import CROP_MODES, MODES
from talon.evaluate.plots import all_plots
from talon.evaluate.predict import (
    CropSpec,
    FrameReader,
    ModelKeypoints,
    SequencePrediction,
    mark_unreadable,
    predict_sequence,
    predict_sequence_online,
)
from talon.evaluate.results import (
    HEADLINE,
    NEAR_TURN_KEY,
    finite,
    frame_table,
    summary,
    write_csv,
    write_predictions,
    write_summary,
)
from talon.geometry.metrics import DEPTH_BINS
from talon.inference import PoseEstimator
from talon.inference.source import ModelSource, resolve_model
from talon.storage.files import check_output, staged_output
from talon.storage.location import check_remote_output, is_remote, upload_folder
from talon.tracking.runs import (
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
COMMAND = "talon evaluate"  # the writer named in the output folder's ledger (talon.storage.files.LEDGER)


class EvaluationError(InputError):
    """An evaluation that cannot run as asked (mismatched keypoint model, an output folder not ours, ...)."""


METRICS = (*HEADLINE, *(f"{k}_median" for k in HEADLINE), "E_t", "ADD", "ADD_0.1d",
           *(f"ADD_0.1d_{b}" for b in DEPTH_BINS), "failures", "frames")
ONLINE_KEY, DELTA_KEY = "online", "online_minus_offline"  # the summary's sections in mode `both`
TURN_METRICS = ("nearer_turn", "E_R_deg_up_to_turn_median")  # of the near-symmetry read-out


@dataclass(frozen=True)
class EvalJob:
    """What to evaluate and where results go; `tracking_uri` None means the work folder's store."""

    model: str
    data: Path
    format: str
    split: str
    crop: str = "gt"
    out: Path | str | None = None  # a folder, or an object-store URI (written locally first, then uploaded)
    workdir: Path = Path("work")
    overrides: dict[str, Any] = field(default_factory=dict)
    mlflow: bool = True
    backend: str = "torch"
    mode: str = "offline"

    def __post_init__(self) -> None:
        if self.crop not in CROP_MODES:
            raise EvaluationError(f"--crop {self.crop!r}: expected one of {', '.join(CROP_MODES)}")
        if self.mode not in MODES:
            raise EvaluationError(f"--mode {self.mode!r}: expected one of {', '.join(MODES)}")


@dataclass(frozen=True)
class EvalResult:
    """Where the files went (`out`, a local folder, and `uri` when `--out` named an object store: `out` is then
    the local copy that was uploaded), the summary written to `summary.json`, and the MLflow run (None with no
    run)."""

    out: Path
    summary: dict
    run_id: str | None
    uri: str | None = None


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


def predict_with(estimator: PoseEstimator, dataset: Dataset, index: int, crop: str, online: bool = False
                 ) -> SequencePrediction:
    """One sequence through the model (the unit both the local loop and the Ray actors run): offline windows
    (`predict_sequence`) or, `online`, the causal window of each frame (`predict_sequence_online`)."""
    sequence = dataset.sequences[index]
    reader = FrameReader(sequence)
    if online:
        prediction = predict_sequence_online(sequence, estimator, reader, crop)
    else:
        prediction = predict_sequence(sequence, ModelKeypoints(estimator, reader), CropSpec.of(estimator.cfg.data),
                                      estimator.cfg.data.clip_len, estimator.keypoints.points, crop)
    return mark_unreadable(prediction, reader.unreadable)


def predict_local(estimator: PoseEstimator, dataset: Dataset, crop: str, online: bool = False
                  ) -> Iterable[SequencePrediction]:
    """Every sequence in this process, with a progress bar."""
    bar = tqdm(range(len(dataset.sequences)), desc="evaluate online" if online else "evaluate", unit="seq")
    for i in bar:
        pred = predict_with(estimator, dataset, i, crop, online)
        bar.set_postfix_str(f"{pred.sequence}: {int(pred.ok.sum())}/{len(pred.ok)} poses")
        yield pred


def _default_out(job: EvalJob, source: ModelSource, dataset: Dataset) -> Path:
    """`<workdir>/evaluations/<model>-<key>_<data>_<split>_<crop>`; the key tells apart models whose folders
    share a name (every `runs:/<id>/checkpoint` is called `checkpoint`)."""
    key = hashlib.sha256(f"{source.uri}|{source.version}|{source.run_id}|{source.folder}".encode()).hexdigest()[:8]
    model = source.name + (f"-v{source.version}" if source.version else "") + f"-{key}"
    mode = "" if job.mode == "offline" else f"_{job.mode}"
    return Path(job.workdir) / "evaluations" / f"{model}_{Path(dataset.root).name}_{job.split}_{job.crop}{mode}"


Predict = Callable[[ModelSource, Dataset, bool], Iterable[SequencePrediction]]
"""`(source, dataset, online) -> predictions` of every sequence, offline windows or (`online`) causal ones."""


def run_evaluation(job: EvalJob, predict: Predict) -> EvalResult:
    """Resolve the model, check the data, get predictions from `predict`, write and log. Mode `both` writes
    the offline evaluation in `out` and the online one in `out/online`, and the summary holds the online
    figures and their difference from the offline ones (`ONLINE_KEY`, `DELTA_KEY`)."""
    store = Store.for_workdir(job.workdir)
    source = resolve_model(job.model, store.tracking_uri, backend=job.backend)
    dataset = read_dataset(job.data, job.format, job.split)
    cfg, keypoints = source.card(job.overrides)
    check_keypoints(keypoints, dataset, job.model)
    spec = CropSpec.of(cfg.data)
    uri = str(job.out) if job.out is not None and is_remote(str(job.out)) else None
    out = Path(job.out) if job.out is not None and uri is None else _default_out(job, source, dataset)
    if uri is not None:
        check_remote_output(uri, COMMAND)
    check_output(out, COMMAND)
    info = {"model": job.model, "model_version": source.version, "training_run_id": source.run_id,
            "data": str(Path(job.data).resolve()), "format": job.format, "split": job.split, "crop": job.crop,
            "crop_effective": "full frames (model trained on full frames)" if spec.full_frames else job.crop,
            "backend": job.backend, "readout": cfg.model.decoder.readout}
    runs = {"offline": [False], "online": [True], "both": [False, True]}[job.mode]
    tables = {online: frame_table(dataset, {p.sequence: p for p in predict(source, dataset, online)})
              for online in runs}
    results = {online: finite(summary(table, dataset.keypoints,
                                      {**info, "mode": "online" if online else "offline"}))
               for online, table in tables.items()}
    result = results[runs[0]]
    if len(runs) == 2:
        result = {**result, ONLINE_KEY: results[True], DELTA_KEY: online_delta(results[False], results[True])}
    with staged_output(out, COMMAND) as tmp:
        for online, table in tables.items():
            folder = tmp / "online" if online and len(runs) == 2 else tmp
            folder.mkdir(exist_ok=True)
            write_csv(table, folder / "per_frame.csv")
            write_predictions(table, folder / "predictions.npz")
            write_summary(result if folder == tmp else results[online], folder)
            all_plots(table, dataset, folder / "plots")
    if uri is not None:  # the summary last: a reader who finds it finds the rest
        upload_folder(out, uri, last="summary.json", prune=True)
    run_id = log_evaluation(store, job, source, dataset, result, out) if job.mlflow else None
    return EvalResult(out=out, summary=result, run_id=run_id, uri=uri)


def online_delta(offline: Mapping[str, Any], online: Mapping[str, Any]) -> dict[str, float]:
    """Online minus offline for each metric `eval_metrics` logs that both have."""
    return {k: float(online[k]) - float(offline[k]) for k in METRICS
            if offline.get(k) is not None and online.get(k) is not None}


def eval_metrics(result: Mapping[str, Any], split: str) -> dict[str, float]:
    """The MLflow metrics of an evaluation: `<split>/<metric>` (means, medians, ADD-0.1d by range, failures),
    and for mode `both` also `<split>/online/<metric>` and `<split>/online_minus_offline/<metric>`."""
    metrics = {f"{split}/{k}": float(result[k]) for k in METRICS if result.get(k) is not None}
    turn = result.get(NEAR_TURN_KEY) or {}
    metrics.update({f"{split}/{k}": float(turn[k]) for k in TURN_METRICS if turn.get(k) is not None})
    if ONLINE_KEY in result:
        metrics.update(eval_metrics(result[ONLINE_KEY], f"{split}/online"))
        metrics.update({f"{split}/{DELTA_KEY}/{k}": v for k, v in result[DELTA_KEY].items()})
    return metrics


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
    mode = "" if job.mode == "offline" else f"/{job.mode}"
    run_id = new_run(store, experiment_id, f"eval/{Path(dataset.root).name}/{job.split}/{job.crop}{mode}", tags)
    log_params(store, run_id, {"model": job.model, "model_version": source.version, "data": result["data"],
                               "format": job.format, "split": job.split, "crop": job.crop, "mode": job.mode,
                               "backend": job.backend, "readout": result["readout"], "frames": result["frames"],
                               "sequences": result["sequences"]})
    try:
        log_metrics(store, run_id, eval_metrics(result, job.split), step=0)
        log_artifact(store, run_id, out, "evaluation")
    except BaseException:
        end_run(store, run_id, "FAILED")
        raise
    end_run(store, run_id)
    return run_id
