"""Sweeps: one Ray Tune function trial per configuration of a search space, each fitting a `TorchTrainer`.

Train V2 style (DESIGN section 10): the trial function builds the trainer and Train's metrics reach Tune through
`TuneReportCallback`, so ASHA can stop a weak trial at any epoch; the loop's own early stopping stays. MLflow: one
parent run per sweep (stable name `sweep/<name>`), one nested run per trial with the sampled keys and the full
resolved config as params; the results table is an artifact of the parent and the best trial's checkpoint is
registered as `talon` with an alias.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ray import tune
from ray.train._internal.session import get_session
from ray.tune.integration.ray_train import TuneReportCallback
from ray.tune.schedulers import ASHAScheduler, FIFOScheduler

from talon.cli.errors import InputError
from talon.config.schema import load_config
from talon.data.embedded import DEMO, SMOKE, ensure_synthetic
from talon.storage.location import storage_uri
from talon.tracking.runs import (
    Store,
    children,
    end_run,
    ensure_experiment,
    ensure_run,
    find_run,
    log_params,
    register_model,
    set_tags,
)
from talon.train.driver import MODEL_NAME, TrainJob, dataset_tag, fit, start_tracking
from talon.train.report import SAMPLED, ablation_table, log_report
from talon.train.space import ROW_KEY, SearchSpace

SYNTHETIC_SIZES = {"smoke": SMOKE, "demo": DEMO}
TRIAL_TAG = "tune.trial_id"  # on each trial's MLflow run: the Tune trial it belongs to
TRIAL_CPUS = 0.25  # the trial function only waits on its trainer; its workers claim their own CPUs


@dataclass(frozen=True)
class Sweep:
    space: SearchSpace
    workdir: Path
    overrides: dict[str, Any]
    experiment: str = "talon"
    alias: str = "champion"
    storage: str | None = None  # a shared URI on a cluster; default: <workdir>/ray_results

    def __post_init__(self) -> None:
        # Tune runs each trial in its own folder: every path a trial sees must be absolute.
        object.__setattr__(self, "workdir", Path(self.workdir).resolve())

    @property
    def parent_name(self) -> str:
        return f"sweep/{self.space.name}"

    @property
    def storage_path(self) -> str:
        return storage_uri(self.storage, self.workdir)


def tune_space(space: SearchSpace) -> dict[str, Any]:
    """The search space in Tune's terms (explicit rows become a grid over their indices)."""
    makers = {"grid": lambda a: tune.grid_search(list(a)), "choice": lambda a: tune.choice(list(a)),
              "uniform": lambda a: tune.uniform(*a), "loguniform": lambda a: tune.loguniform(*a),
              "randint": lambda a: tune.randint(*a)}
    out = {key: makers[kind](args) for key, spec in space.param_space.items() for kind, args in spec.items()}
    if space.configs:
        out[ROW_KEY] = tune.grid_search(list(range(len(space.configs))))
    return out


def trial_count(space: SearchSpace) -> int:
    """How many trials the sweep runs: grid sizes (and rows) multiplied, times `num_samples`."""
    sizes = [len(args) for spec in space.param_space.values() for kind, args in spec.items() if kind == "grid"]
    if space.configs:
        sizes.append(len(space.configs))
    return space.num_samples * (1 if not sizes else list(itertools.accumulate(sizes, lambda a, b: a * b))[-1])


def _data_root(sweep: Sweep) -> Path:
    ds = sweep.space.dataset
    if ds.root:
        return Path(ds.root).resolve()
    return ensure_synthetic(sweep.workdir, SYNTHETIC_SIZES[ds.synthetic], fmt=ds.format)


def _trial_stopped() -> bool:
    """Whether Tune has stopped this trial: its stop ends the trial's session (`get_session()` is None after it)
    and only then lets the trial's actor end, so the trial's `TorchTrainer` can fail in between. `fit` then leaves
    the run's status to `_close_stopped_runs`, the one writer after a stop. (With `reuse_actors`, which sweeps
    leave off, Tune would reset the session instead of ending it.)"""
    return get_session() is None


def run_trial(sampled: dict[str, Any], sweep: Sweep, parent_run_id: str, data: str, store: Store) -> None:
    """The Tune function trainable: build this trial's config, its MLflow child run (in the sweep's own store: a
    trial runs in a Ray worker, whose environment need not name the driver's tracking server) and its
    `TorchTrainer`."""
    space = sweep.space
    res = space.resources
    resources = {"train.num_workers": res.workers, "train.use_gpu": res.gpus_per_worker > 0}
    cfg = load_config(space.base, {**resources, **space.trial_overrides(sampled), **sweep.overrides})
    name = tune.get_context().get_trial_name()
    job = TrainJob(cfg=cfg, workdir=sweep.workdir, data=Path(data), format=space.dataset.format,
                   run_name=f"{space.name}-{name}", experiment=sweep.experiment, cpus_per_worker=res.cpus_per_worker,
                   gpus_per_worker=res.gpus_per_worker, metric=space.metric, mode=space.mode,
                   callbacks=(TuneReportCallback(),), storage=sweep.storage, store=store, stopped=_trial_stopped)
    # Tune saves its experiment's state every few seconds, not at each trial's end: a sweep stopped just after a
    # trial finished restarts that trial on `--resume`. Its MLflow run says it finished; it is kept as it is.
    done = find_run(store, ensure_experiment(store, sweep.experiment), job.run_name, parent_run_id)
    if done is not None and store.client().get_run(done).info.status == "FINISHED":
        print(f"trial {name}: its run {done} finished before the sweep stopped; kept, not trained again", flush=True)
        return
    store, run_id = start_tracking(job, parent_run_id=parent_run_id)
    set_tags(store, run_id, {TRIAL_TAG: tune.get_context().get_trial_id()})
    log_params(store, run_id, {f"{SAMPLED}{k}": v for k, v in space.trial_overrides(sampled).items()})
    fit(job, store, run_id)


def _scheduler(space: SearchSpace):
    s = space.scheduler
    if s.type == "fifo":
        return FIFOScheduler()
    return ASHAScheduler(time_attr=s.time_attr, max_t=s.max_t, grace_period=s.grace_period,
                         reduction_factor=s.reduction_factor)


def _close_stopped_runs(store: Store, experiment_id: str, parent: str, results: tune.ResultGrid) -> None:
    """Close the runs of the trials Tune stopped. A stopped trial is interrupted inside `fit`: its actor may end
    before `fit` returns (the run is left RUNNING), and `fit` writes nothing once the trial is stopped
    (`_trial_stopped`); a run is FAILED only when its trainer failed just before the stop reached the trial. Tune's
    own trial states decide: a trial in state ERROR failed, any other was stopped without error (by the scheduler
    or the experiment's end), so its run is KILLED. Runs are matched to trials by the `TRIAL_TAG` tag."""
    analysis = tune.ExperimentAnalysis(results.experiment_path, storage_filesystem=results.filesystem)
    errored = {trial.trial_id for trial in analysis.trials if trial.status == "ERROR"}
    for run in children(store, experiment_id, parent):
        if run.info.status in ("RUNNING", "FAILED"):
            failed = run.data.tags.get(TRIAL_TAG) in errored
            end_run(store, run.info.run_id, "FAILED" if failed else "KILLED")


def _check_same_data(store: Store, experiment_id: str, parent: str, dataset: str, name: str) -> None:
    """A resumed sweep must be the sweep its trials in MLflow belong to. Trials that trained on another dataset
    (`format:root`, their `dataset` tag: the demo's sweep and its smoke test's share the space's name) are
    refused, not silently restored."""
    other = sorted({run.data.tags.get("dataset") for run in children(store, experiment_id, parent)} - {dataset, None})
    if other:
        raise InputError(f"sweep {name!r}: its trials in MLflow ({store.tracking_uri}) trained on {other[0]}, not "
                         f"{dataset}; use another --workdir, or give the space another `name`")


def run_sweep(sweep: Sweep, resume: bool = False) -> dict[str, Any]:
    """Run (or, with `resume`, finish) a sweep; returns the parent run id, the table and the best trial."""
    space = sweep.space
    store = Store.for_workdir(sweep.workdir)
    experiment_id = ensure_experiment(store, sweep.experiment)
    if not resume and (old := find_run(store, experiment_id, sweep.parent_name)) and children(store, experiment_id,
                                                                                              old):
        raise InputError(f"sweep {space.name!r}: already has trials in MLflow ({store.tracking_uri}); pass --resume to "
                         f"finish it, or give the space another `name`")
    parent = ensure_run(store, experiment_id, sweep.parent_name, tags={"sweep": space.name})
    log_params(store, parent, {"space": str(space.path), "base": space.base, "metric": space.metric,
                               "trials": trial_count(space)})
    data = _data_root(sweep)
    if resume:
        _check_same_data(store, experiment_id, parent, dataset_tag(space.dataset.format, data), space.name)
    trainable = tune.with_resources(tune.with_parameters(run_trial, sweep=sweep, parent_run_id=parent, data=str(data),
                                                         store=store),
                                    {"cpu": TRIAL_CPUS})
    path = f"{sweep.storage_path}/{sweep.parent_name.replace('/', '-')}"
    if resume and tune.Tuner.can_restore(path):
        tuner = tune.Tuner.restore(path, trainable=trainable, resume_errored=True)
    else:
        tuner = tune.Tuner(
            trainable,
            param_space=tune_space(space),
            tune_config=tune.TuneConfig(metric=space.metric, mode=space.mode, num_samples=space.num_samples,
                                        scheduler=_scheduler(space),
                                        max_concurrent_trials=space.max_concurrent_trials),
            run_config=tune.RunConfig(name=sweep.parent_name.replace("/", "-"), storage_path=sweep.storage_path),
        )
    results = tuner.fit()
    _close_stopped_runs(store, experiment_id, parent, results)
    table = ablation_table(store, experiment_id, parent, space.metric, space.mode)
    log_report(store, parent, table, sweep.workdir / "reports" / space.name)
    best = table.best_run_id()
    if best is not None:
        register_model(store, best, "checkpoint", MODEL_NAME, sweep.alias)
    end_run(store, parent, "FINISHED" if not results.errors else "FAILED")
    return {"parent_run_id": parent, "table": table, "best_run_id": best, "errors": len(results.errors),
            "experiment_path": results.experiment_path}

