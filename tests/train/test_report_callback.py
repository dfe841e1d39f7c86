"""`MlflowReportCallback` in process, on a real SQLite store: what Ray Train's controller does with it (log each
committed report's numbers at step = epoch, and the resolved precision once), and what every training worker does
with it (unpickle it, which must not import MLflow: the workers never log)."""

from __future__ import annotations

import json
import pickle
import subprocess
import sys

from talon.tracking.runs import Store, ensure_experiment, ensure_run
from talon.train.report_callback import MlflowReportCallback
from talon.train.report_keys import RESOLVED_PRECISION_KEY

PROBE = ("import json, pickle, sys; pickle.loads(sys.stdin.buffer.read()); "
         "print(json.dumps(sorted(m for m in ('mlflow', 'talon.tracking.runs') if m in sys.modules)))")


def _modules_after_unpickling(payload: bytes) -> list[str]:
    """The MLflow modules a fresh interpreter holds after unpickling `payload` (as a Ray worker does)."""
    done = subprocess.run([sys.executable, "-c", PROBE], input=payload, capture_output=True, check=True, timeout=120)
    return json.loads(done.stdout)


def test_the_callback_logs_each_report_at_its_epoch_and_the_precision_once(tmp_path) -> None:
    store = Store.for_workdir(tmp_path)
    run_id = ensure_run(store, ensure_experiment(store, "talon"), "reports")
    callback = pickle.loads(pickle.dumps(MlflowReportCallback(store, run_id)))  # the controller's copy
    callback.after_report(None, [{"epoch": 0, "train/loss": 2.5, "note": "text", RESOLVED_PRECISION_KEY: "fp32"}],
                          None)
    callback.after_report(None, [{"epoch": 1, "train/loss": 1.5}], None)
    client = store.client()
    assert [(m.step, m.value) for m in client.get_metric_history(run_id, "train/loss")] == [(0, 2.5), (1, 1.5)]
    run = client.get_run(run_id)
    assert run.data.params[RESOLVED_PRECISION_KEY] == "fp32"
    assert "note" not in run.data.metrics and "epoch" not in run.data.metrics
    assert callback.pending == [] and not callback.outage


def test_a_worker_unpickles_the_callback_without_importing_mlflow(tmp_path) -> None:
    store = Store.for_workdir(tmp_path)
    assert _modules_after_unpickling(pickle.dumps(MlflowReportCallback(store, "run"))) == []
    # what the callback held before: a `Store`, whose module imports MLflow
    assert _modules_after_unpickling(pickle.dumps(store)) == ["mlflow", "talon.tracking.runs"]
