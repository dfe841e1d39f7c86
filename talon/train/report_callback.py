"""The MLflow side of Ray Train's reports: `MlflowReportCallback` runs on Ray Train's controller and logs every
committed report to the run.

A module of its own, with nothing heavier than Ray Train: the controller and every training worker unpickle the
callback (it travels in the run's config), importing its module, on every run; kept in `talon.train.driver`, it
would import torch, the model and the plots too (docs/results.md, "Measurements behind defaults"). It holds the
store's fields (its URIs), not a `Store`, and imports the MLflow client where it logs: the workers never log, and
unpickling a `Store` would make each of them import MLflow before its first step (about 1 s of CPU each on 2
cores).
"""

from __future__ import annotations

import os
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import asdict
from typing import TYPE_CHECKING, Any

from ray.train import UserCallback

from talon.train.report_keys import RESOLVED_PRECISION_KEY

if TYPE_CHECKING:
    from talon.tracking.runs import Store

# The REST client retries a refused connection for minutes by default; the report callback runs on Ray Train's
# controller, so it tries once and keeps the metrics for the next report instead.
RETRIES_ENV = "MLFLOW_HTTP_REQUEST_MAX_RETRIES"


@contextmanager
def _one_try() -> Iterator[None]:
    """MLflow REST calls inside fail at once on an unreachable server (unless the user set the retries)."""
    if RETRIES_ENV in os.environ:
        yield
        return
    os.environ[RETRIES_ENV] = "0"
    try:
        yield
    finally:
        os.environ.pop(RETRIES_ENV, None)


class MlflowReportCallback(UserCallback):
    """Logs rank 0's metrics of every committed `ray.train.report` to the run, step = epoch, on Ray Train's
    controller. Reports the tracking server cannot take wait here, each with its first timestamp, and go with the
    next report that gets through; one line names the outage and one its end."""

    def __init__(self, store: Store, run_id: str) -> None:
        self.store_fields, self.run_id = asdict(store), run_id  # `Store(**store_fields)`, built where it logs
        self.pending: list[tuple[dict[str, float], int, int]] = []  # (metrics, step, timestamp in ms)
        self.params: dict[str, str] = {}
        self.outage = False

    def after_report(self, run_context: Any, metrics: list[dict[str, Any]], checkpoint: Any) -> None:
        values = {k: v for k, v in metrics[0].items() if k != "epoch" and isinstance(v, (int, float))}
        self.pending.append((values, int(metrics[0]["epoch"]), int(time.time() * 1000)))
        if RESOLVED_PRECISION_KEY in metrics[0]:
            self.params[RESOLVED_PRECISION_KEY] = metrics[0][RESOLVED_PRECISION_KEY]
        self.flush()

    def flush(self) -> None:
        from talon.tracking.runs import UNREACHABLE, Store, log_metrics, log_params

        store = Store(**self.store_fields)
        try:
            with _one_try():
                while self.pending:
                    values, step, stamp = self.pending[0]
                    log_metrics(store, self.run_id, values, step, timestamp_ms=stamp)
                    self.pending.pop(0)
                if self.params:
                    log_params(store, self.run_id, self.params)
                    self.params = {}
        except UNREACHABLE as err:
            if not self.outage:
                print(f"MLflow tracking store {store.tracking_uri} unreachable ({type(err).__name__}); training "
                      "goes on and its metrics are logged when the store answers again", flush=True)
            self.outage = True
            return
        if self.outage:
            print(f"MLflow tracking store {store.tracking_uri} answers again; the metrics kept meanwhile are "
                  "logged", flush=True)
        self.outage = False
