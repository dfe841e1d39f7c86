"""The one module that talks to MLflow.

Default store: an SQLite file plus an artifact folder inside the work folder (MLflow 3.13+ refuses the plain
`./mlruns` file store); `MLFLOW_TRACKING_URI` (e.g. an `http://` server) overrides it. The driver creates the
experiment once and the run with a stable name, so a restarted driver finds and continues the same run; the
driver's Ray Train callback logs each committed epoch's metrics (step = epoch) to that run by id.
"""

from __future__ import annotations

import os
import subprocess
import time
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from mlflow.entities import Metric, Param, RunStatus
from mlflow.exceptions import MlflowException
from mlflow.tracking import MlflowClient
from tenacity import RetryCallState, retry, retry_if_exception_type, stop_after_delay, wait_fixed

from talon.cluster.network import check_listening

MAX_PARAM_LENGTH = 6000
BATCH = 100


@dataclass(frozen=True)
class Store:
    """Where runs go: the tracking URI and, for a new experiment, its artifact root."""

    tracking_uri: str
    artifact_root: str | None

    @classmethod
    def for_workdir(cls, workdir: Path) -> Store:
        uri = os.environ.get("MLFLOW_TRACKING_URI")
        if uri:
            return cls(tracking_uri=uri, artifact_root=None)
        workdir = Path(workdir).resolve()
        workdir.mkdir(parents=True, exist_ok=True)
        return cls(tracking_uri=f"sqlite:///{workdir / 'mlflow.db'}", artifact_root=(workdir / "mlartifacts").as_uri())

    def client(self) -> MlflowClient:
        return MlflowClient(tracking_uri=self.tracking_uri, registry_uri=self.tracking_uri)

    def ui_command(self, experiment: str) -> str:
        """How to look at `experiment`'s runs in the MLflow UI: the page to open (and the server to start
        first, for a local store)."""
        exp = self.client().get_experiment_by_name(experiment)
        if self.tracking_uri.startswith("http"):
            return f"open {experiment_url(self.tracking_uri, exp.experiment_id if exp else None)}"
        return (f"mlflow ui --backend-store-uri {self.tracking_uri} --host 127.0.0.1 --port 5000, then open "
                f"{experiment_url('http://127.0.0.1:5000', exp.experiment_id if exp else None)}")


# The MLflow UI (3.x) opens an experiment without this tag in its GenAI view ("Send your first trace").
EXPERIMENT_KIND = {"mlflow.experimentKind": "custom_model_development"}
# MLflow 3.18's UI lets a global GenAI / Model training switch (default GenAI, kept in the browser) override the
# experiment's kind; a link that names the workflow opens the runs table whatever the browser remembers.
WORKFLOW = "workflowType=machine_learning"


def experiment_url(server: str, experiment_id: str | None) -> str:
    """The UI page of an experiment's training runs (the experiment list when `experiment_id` is None)."""
    page = f"experiments/{experiment_id}" if experiment_id is not None else "experiments"
    return f"{server.rstrip('/')}/#/{page}?{WORKFLOW}"


def ensure_experiment(store: Store, name: str) -> str:
    """The experiment's id, creating it (with the store's artifact root, as a model-training experiment) if it
    does not exist."""
    client = store.client()
    exp = client.get_experiment_by_name(name)
    if exp is not None:
        return exp.experiment_id
    return client.create_experiment(name, artifact_location=store.artifact_root, tags=EXPERIMENT_KIND)


def find_run(store: Store, experiment_id: str, run_name: str, parent_run_id: str | None = None) -> str | None:
    """The id of the run called `run_name` (under `parent_run_id` when given), or None."""
    query = f"tags.`mlflow.runName` = '{run_name}'"
    if parent_run_id:
        query += f" and tags.`mlflow.parentRunId` = '{parent_run_id}'"
    found = store.client().search_runs([experiment_id], filter_string=query, max_results=1)
    return found[0].info.run_id if found else None


def children(store: Store, experiment_id: str, parent_run_id: str) -> list:
    """The runs nested under `parent_run_id` (a sweep's trials)."""
    return store.client().search_runs([experiment_id], filter_string=f"tags.`mlflow.parentRunId` = '{parent_run_id}'",
                                      max_results=5000)


def ensure_run(store: Store, experiment_id: str, run_name: str, tags: Mapping[str, str] | None = None,
               parent_run_id: str | None = None) -> str:
    """The id of the run called `run_name` (under `parent_run_id` when given), created if absent."""
    client = store.client()
    run_id = find_run(store, experiment_id, run_name, parent_run_id)
    if run_id is not None:
        client.update_run(run_id, status=RunStatus.to_string(RunStatus.RUNNING))
        return run_id
    all_tags = dict(tags or {})
    if parent_run_id:
        all_tags["mlflow.parentRunId"] = parent_run_id
    return client.create_run(experiment_id, run_name=run_name, tags=all_tags).info.run_id


def new_run(store: Store, experiment_id: str, run_name: str, tags: Mapping[str, str]) -> str:
    """A new run (for one-shot work such as an evaluation: a rerun is another run, not a continuation)."""
    return store.client().create_run(experiment_id, run_name=run_name, tags=dict(tags)).info.run_id


def run_experiment(store: Store, run_id: str) -> str | None:
    """The experiment id of run `run_id`, or None when this store has no such run."""
    try:
        return store.client().get_run(run_id).info.experiment_id
    except MlflowException:
        return None


def log_params(store: Store, run_id: str, params: Mapping[str, Any]) -> None:
    """Log params not yet on the run (MLflow refuses to change a logged param, and resumes log again)."""
    client = store.client()
    have = client.get_run(run_id).data.params
    items = [Param(k, str(v)[:MAX_PARAM_LENGTH]) for k, v in params.items() if k not in have]
    for i in range(0, len(items), BATCH):
        client.log_batch(run_id, params=items[i:i + BATCH])


def log_metrics(store: Store, run_id: str, metrics: Mapping[str, float], step: int,
                timestamp_ms: int | None = None) -> None:
    """Log `metrics` at `step`. A retry with the same `timestamp_ms` counts nothing twice: MLflow's SQL store keys
    a metric by (run, key, step, timestamp, value) and drops an exact repeat."""
    now = int(time.time() * 1000) if timestamp_ms is None else timestamp_ms
    items = [Metric(k, float(v), now, step) for k, v in metrics.items()]
    store.client().log_batch(run_id, metrics=items)


def log_missing_metrics(store: Store, run_id: str, history: list[dict[str, float]], step_key: str = "epoch") -> None:
    """Log each value of `history` (one row per step, `step_key` naming the step) that the run does not hold
    yet, such as those reported while the tracking server was down."""
    client = store.client()
    keys = {k for row in history for k in row if k != step_key}
    have = {k: {m.step for m in client.get_metric_history(run_id, k)} for k in keys}
    for row in history:
        step = int(row[step_key])
        missing = {k: v for k, v in row.items() if k != step_key and step not in have[k]}
        if missing:
            log_metrics(store, run_id, missing, step)


# What a call to an unreachable tracking server raises: the REST client wraps connection errors in
# `MlflowException`; a local store's filesystem or database errors are `OSError`s.
UNREACHABLE = (MlflowException, OSError)


def wait_until_reachable(store: Store, run_id: str, timeout_s: float, poll_s: float = 5.0) -> None:
    """Return once the tracking store answers for `run_id` (asked every `poll_s` seconds), printing one line if
    it does not at first; after `timeout_s` raise `TrackingUnavailable` naming the store."""

    def say_once(state: RetryCallState) -> None:
        if state.attempt_number == 1:
            print(f"MLflow tracking store {store.tracking_uri} unreachable; waiting up to {timeout_s:.0f} s "
                  "for it to log the run's end", flush=True)

    @retry(retry=retry_if_exception_type(UNREACHABLE), stop=stop_after_delay(timeout_s), wait=wait_fixed(poll_s),
           before_sleep=say_once, reraise=True)
    def ask() -> None:
        store.client().get_run(run_id)

    try:
        ask()
    except UNREACHABLE as err:
        raise TrackingUnavailable(f"MLflow tracking store {store.tracking_uri}: unreachable for "
                                  f"{timeout_s:.0f} s ({err})") from err


def check_tracking_uri(tracking_uri: str | None = None) -> None:
    """Refuse (`InputError`) an http(s) tracking URI (default `MLFLOW_TRACKING_URI`) where no server listens,
    before a command starts: MLflow's client would retry it for minutes."""
    uri = tracking_uri or os.environ.get("MLFLOW_TRACKING_URI")
    if uri and uri.startswith(("http://", "https://")):
        check_listening(uri, "MLflow tracking URI", "start the server, or point MLFLOW_TRACKING_URI at one that runs")


class TrackingUnavailable(RuntimeError):
    """The tracking store stayed unreachable for longer than a run waits for it."""


def set_tags(store: Store, run_id: str, tags: Mapping[str, str]) -> None:
    client = store.client()
    for k, v in tags.items():
        client.set_tag(run_id, k, str(v))


def log_artifact(store: Store, run_id: str, path: Path, artifact_path: str | None = None) -> None:
    """Log a file or a whole folder."""
    client = store.client()
    if Path(path).is_dir():
        client.log_artifacts(run_id, str(path), artifact_path)
    else:
        client.log_artifact(run_id, str(path), artifact_path)


def end_run(store: Store, run_id: str, status: str = "FINISHED") -> None:
    store.client().set_terminated(run_id, status)


def register_model(store: Store, run_id: str, artifact_path: str, name: str, alias: str) -> str:
    """Register the run's artifact folder `artifact_path` as a new version of `name` and point `alias` at it."""
    client = store.client()
    if not client.search_registered_models(filter_string=f"name = '{name}'"):
        client.create_registered_model(name)
    source = f"{client.get_run(run_id).info.artifact_uri}/{artifact_path}"
    version = client.create_model_version(name, source, run_id=run_id).version
    client.set_registered_model_alias(name, alias, version)
    return str(version)


def git_commit(cwd: Path | None = None) -> str:
    """The source's git commit, or 'unknown' outside a checkout (a `ray job submit` working dir)."""
    try:
        out = subprocess.run(["git", "rev-parse", "HEAD"], cwd=cwd or Path(__file__).parent, capture_output=True,
                             text=True, timeout=5, check=True)
        return out.stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return "unknown"
