"""The training driver: shards the data, sets up the MLflow run and fits a Ray Train V2 `TorchTrainer`.

Everything a run writes lives under one work folder: `data/` (generated data), `shards/`, `ray_results/`
(Ray Train storage: checkpoints, restored from when a run of the same name is started again), `mlflow.db`
and `mlartifacts/`, unless `TrainJob.storage` names other Ray storage (an `s3://` URI: `talon.storage.location`) and
`MLFLOW_TRACKING_URI` another tracking server. Run names are stable, never timestamped.

A tracking outage does not stop training: checkpoints go to Ray storage only, the epoch metrics a report could
not log wait in `talon.train.report_callback`, and the end of `fit` logs whatever the run still lacks from the
checkpoint's history, so every epoch's metrics are in MLflow exactly once.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ray.train import CheckpointConfig, FailureConfig, RunConfig, ScalingConfig
from ray.train.torch import TorchTrainer

from talon.cli.signals import Stopped, interruptibly
from talon.config.schema import TalonConfig, dump_yaml
from talon.config.settings import flatten
from talon.data.shard_splits import shard_splits
from talon.model.checkpoint import TRACKING_FILE, read_state, write_tracking
from talon.storage.location import local_checkpoint, put_file, storage_uri
from talon.tracking.plots import training_curves
from talon.tracking.runs import (
    UNREACHABLE,
    Store,
    end_run,
    ensure_experiment,
    ensure_run,
    git_commit,
    log_artifact,
    log_missing_metrics,
    log_params,
    register_model,
    set_tags,
    wait_until_reachable,
)
from talon.train.report_callback import MlflowReportCallback
from talon.train.worker_main import train_loop_per_worker

DEFAULT_EXPERIMENT = "talon"
MODEL_NAME = "talon"


@dataclass(frozen=True)
class TrainJob:
    """One training run. `cpus_per_worker` below 1 leaves CPU for Ray Data on small machines;
    `gpus_per_worker` applies when `cfg.train.use_gpu`. `storage`: Ray storage (a local folder or an object-store
    URI; default `<workdir>/ray_results`). `tracking_wait_s`: how long the end of the run waits for an
    unreachable tracking server. `stopped`: true once whatever runs this job has stopped it (Tune stopping
    its trial); an error that follows is the stop's doing, and the run's status is left to the stopper."""

    cfg: TalonConfig
    workdir: Path
    data: Path
    format: str
    run_name: str = "train"
    experiment: str = DEFAULT_EXPERIMENT
    cpus_per_worker: float = 1.0
    gpus_per_worker: float = 1.0
    max_failures: int = 2
    keep_checkpoints: int = 2
    torch_threads: int = 1
    fault: dict[str, Any] = field(default_factory=dict)
    stop_after_epoch: int | None = None
    register_alias: str | None = None
    metric: str = "val/E_P"
    mode: str = "min"
    callbacks: tuple = ()
    storage: str | None = None
    tracking_wait_s: float = 600.0
    store: Store | None = None  # default: `Store.for_workdir(workdir)`, which reads this process's environment
    stopped: Callable[[], bool] = lambda: False  # nothing outside stops a plain run

    def __post_init__(self) -> None:
        # Absolute paths: Ray workers and Tune trials run in other folders than the driver.
        object.__setattr__(self, "workdir", Path(self.workdir).resolve())
        object.__setattr__(self, "data", Path(self.data).resolve())


@dataclass(frozen=True)
class TrainOutcome:
    run_id: str
    store: Store
    best_checkpoint: Path
    latest_checkpoint: Path
    metrics: dict[str, Any]
    history: list[dict[str, float]]


def _score(metrics: dict[str, Any], metric: str, mode: str) -> float:
    """The ranking metric as a number to minimise; a missing or NaN value ranks last."""
    value = float(metrics.get(metric, float("nan")))
    if value != value:
        return float("inf")
    return value if mode == "min" else -value


def dataset_tag(fmt: str, data: Path | str) -> str:
    """The `dataset` tag of a training run: `format:resolved root` (what a resumed sweep compares)."""
    return f"{fmt}:{Path(data).resolve()}"


def start_tracking(job: TrainJob, parent_run_id: str | None = None) -> tuple[Store, str]:
    """Create (or find) the experiment and the run, with the flattened config as params."""
    store = job.store or Store.for_workdir(job.workdir)
    experiment_id = ensure_experiment(store, job.experiment)
    run_id = ensure_run(store, experiment_id, job.run_name, parent_run_id=parent_run_id)
    log_params(store, run_id, flatten(job.cfg))
    weights = job.cfg.model.backbone.weights
    set_tags(store, run_id, {"dataset": dataset_tag(job.format, job.data), "git_commit": git_commit(),
                             "backbone_weights": weights or "random-init"})
    return store, run_id


def close_interrupted_run(store: Store, run_id: str, stop: BaseException, stopped: bool) -> None:
    """End the run of a fit that `stop` interrupted: KILLED on a signal (SIGTERM's `Stopped`, Ctrl-C), FAILED on any
    other error; left as it is when whatever runs the job (Tune) had `stopped` it before, since the failure is then
    the stop's doing and the status the stopper's to write. An unreachable tracking server is reported, not
    raised, so that `stop` propagates."""
    if stopped:
        return
    status = "KILLED" if isinstance(stop, Stopped | KeyboardInterrupt) else "FAILED"
    try:
        end_run(store, run_id, status)
    except UNREACHABLE as err:
        print(f"could not mark run {run_id} {status}: {err}", flush=True)


def fit(job: TrainJob, store: Store, run_id: str) -> TrainOutcome:
    """Run the `TorchTrainer` to the end (or early stop) and log the checkpoint and config to MLflow."""
    shards = shard_splits(job.cfg, job.workdir, job.data, job.format, storage=job.storage)
    t = job.cfg.train
    trainer = TorchTrainer(
        train_loop_per_worker,
        train_loop_config={
            "config_yaml": dump_yaml(job.cfg),
            "train_shards": str(shards["train"]),
            "val_shards": str(shards["val"]),
            "fault": job.fault,
            "stop_after_epoch": job.stop_after_epoch,
            "torch_threads": job.torch_threads,
        },
        scaling_config=ScalingConfig(num_workers=t.num_workers, use_gpu=t.use_gpu, resources_per_worker={
            "CPU": job.cpus_per_worker, **({"GPU": job.gpus_per_worker} if t.use_gpu else {})}),
        run_config=RunConfig(
            name=job.run_name,
            storage_path=storage_uri(job.storage, job.workdir),
            checkpoint_config=CheckpointConfig(num_to_keep=job.keep_checkpoints, checkpoint_score_attribute=job.metric,
                                               checkpoint_score_order=job.mode),
            failure_config=FailureConfig(max_failures=job.max_failures),
            callbacks=[MlflowReportCallback(store, run_id), *job.callbacks],
        ),
    )
    try:
        result = interruptibly(trainer.fit)  # Train V2 raises TrainingFailedError when the run fails
    except BaseException as stop:
        close_interrupted_run(store, run_id, stop, stopped=job.stopped())
        raise
    best = min(result.best_checkpoints, key=lambda cm: _score(cm[1], job.metric, job.mode))[0]
    cache = Path(job.workdir) / "checkpoints" / job.run_name  # local copies of checkpoints on remote storage
    best_dir, latest_dir = local_checkpoint(best, cache), local_checkpoint(result.checkpoint, cache)
    state, _ = read_state(latest_dir)
    wait_until_reachable(store, run_id, job.tracking_wait_s)
    log_missing_metrics(store, run_id, state.history)
    curves = training_curves(state.history, Path(job.workdir) / "plots" / f"{job.run_name}-curves.png", job.run_name)
    log_artifact(store, run_id, curves, "plots")
    for checkpoint, folder in ((best, best_dir), (result.checkpoint, latest_dir)):
        write_tracking(folder, store.tracking_uri, run_id)
        put_file(folder / TRACKING_FILE, checkpoint)
    log_artifact(store, run_id, best_dir, "checkpoint")
    log_artifact(store, run_id, best_dir / "config.yaml", "config")
    set_tags(store, run_id, {"best_epoch": str(read_state(best_dir)[0].epoch),
                             "stopped_early": str(state.stopped_early)})
    if job.register_alias:
        register_model(store, run_id, "checkpoint", MODEL_NAME, job.register_alias)
    end_run(store, run_id)
    return TrainOutcome(run_id=run_id, store=store, best_checkpoint=best_dir, latest_checkpoint=latest_dir,
                        metrics=dict(result.metrics or {}), history=state.history)
