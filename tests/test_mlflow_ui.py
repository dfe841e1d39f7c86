"""The MLflow UI, in headless Chromium against a real server: the link the project prints opens the training
runs of an experiment it created, not the GenAI start page."""

from __future__ import annotations

from talon.tracking.runs import Store, ensure_experiment, ensure_run, experiment_url


def test_the_printed_link_opens_the_training_runs(mlflow_server, rendered):
    store = Store(tracking_uri=mlflow_server.uri, artifact_root=None)
    experiment = ensure_experiment(store, "ui-check")
    ensure_run(store, experiment, "ui-check-run")
    assert store.ui_command("ui-check") == f"open {experiment_url(mlflow_server.uri, experiment)}"
    dom = rendered(experiment_url(mlflow_server.uri, experiment))
    assert "ui-check-run" in dom  # the runs table
    assert "Send your first trace" not in dom  # the GenAI view a plain link opens in MLflow 3.18
