"""Cluster storage against real servers on loopback: Ray Train and Tune storage in an S3 bucket (moto), MLflow on
PostgreSQL with its artifacts in the same bucket, and a tracking server that goes down in the middle of a run."""

from __future__ import annotations

import math
import threading
import time
from pathlib import Path

import boto3
import pytest
import torch
from runs import reference_job

from talon.evaluate.job import EvalJob, predict_local, run_evaluation
from talon.inference import PoseEstimator
from talon.inference.source import resolve_model
from talon.model.checkpoint import read_tracking
from talon.tracking.runs import Store
from talon.train.driver import TrainJob, TrainOutcome, fit, start_tracking

pytestmark = pytest.mark.integration
KEYS = ("train/loss", "train/loss_hm", "val/loss_hm", "val/E_P", "val/E_R_deg")


def _fit(job: TrainJob) -> TrainOutcome:
    return fit(job, *start_tracking(job))


def _objects(bucket: str, prefix: str) -> set[str]:
    pages = boto3.client("s3").get_paginator("list_objects_v2").paginate(Bucket=bucket, Prefix=prefix)
    return {obj["Key"] for page in pages for obj in page.get("Contents", [])}


def _steps(store: Store, run_id: str, key: str) -> list[int]:
    return sorted(m.step for m in store.client().get_metric_history(run_id, key))


def test_s3_storage_and_postgres_tracking_resume_and_a_killed_worker_continue_exactly(reference_run, s3, tracking,
                                                                                       tiny_dataset, tmp_path,
                                                                                       monkeypatch):
    """The reference job with Ray storage in the bucket and MLflow on PostgreSQL, stopped after epoch 0 and started
    again (restored from the bucket); in epoch 1 it loses rank 1 of its 2 DDP workers, and Ray Train replaces the
    worker and restores epoch 0's checkpoint from the bucket once more. Both restarts continue exactly: the weights
    and every epoch's figures equal the uninterrupted local run's, and every epoch is logged once."""
    local = reference_run  # the same job with <workdir>/ray_results and an MLflow server on SQLite
    monkeypatch.setenv("MLFLOW_TRACKING_URI", tracking.uri)
    storage = s3.uri("ray")
    first = _fit(reference_job(tmp_path / "remote", tiny_dataset, "remote", storage=storage, stop_after_epoch=0))
    assert [row["epoch"] for row in first.history] == [0]
    marker = tmp_path / "killed-once"
    resumed = _fit(reference_job(tmp_path / "remote", tiny_dataset, "remote", storage=storage,
                                 register_alias="champion", max_failures=2,
                                 fault={"epoch": 1, "rank": 1, "marker": str(marker)}))
    assert marker.exists()

    # The resumed run restored epoch 0 from the bucket and went on exactly as the uninterrupted local run.
    assert [row["epoch"] for row in resumed.history] == [0, 1]
    for mine, theirs in zip(resumed.history, local.history, strict=True):
        for key in KEYS:
            assert mine[key] == pytest.approx(theirs[key], rel=1e-5), key
    a = torch.load(local.latest_checkpoint / "model.pt", weights_only=True)
    b = torch.load(resumed.latest_checkpoint / "model.pt", weights_only=True)
    assert a.keys() == b.keys()
    for key in a:
        torch.testing.assert_close(a[key], b[key], rtol=0, atol=1e-6, msg=key)

    # Checkpoints and the shards the workers read live in the bucket, each checkpoint with the run it belongs to;
    # the driver works on local copies.
    keys = _objects(s3.bucket, "ray/")
    assert {"ray/remote/epoch_0000/model.pt", "ray/remote/epoch_0001/model.pt",
            "ray/remote/epoch_0001/tracking.json"} <= keys
    for split in ("train", "val"):
        assert f"ray/shards/{tiny_dataset.name}-{split}-bbox128/manifest.json" in keys, split
    assert not (tmp_path / "remote" / "shards").exists()
    assert resumed.latest_checkpoint.is_relative_to(tmp_path / "remote" / "checkpoints")
    assert read_tracking(resumed.latest_checkpoint) == {"tracking_uri": tracking.uri, "run_id": resumed.run_id}

    # MLflow: one run (the resume continued it) in PostgreSQL, every epoch logged once, artifacts in the bucket,
    # and the alias that Serve and `talon evaluate` load.
    store = resumed.store
    assert first.run_id == resumed.run_id
    for key in KEYS:
        assert _steps(store, resumed.run_id, key) == [0, 1], key
    assert store.client().get_run(resumed.run_id).info.status == "FINISHED"
    artifacts = _objects(s3.bucket, "mlflow/")
    assert any(k.endswith(f"{resumed.run_id}/artifacts/checkpoint/model.pt") for k in artifacts), sorted(artifacts)
    source = resolve_model("models:/talon@champion", cache_dir=tmp_path / "cache")  # as a Serve replica loads it
    assert source.run_id == resumed.run_id
    assert (source.folder / "model.pt").read_bytes() == (resumed.best_checkpoint / "model.pt").read_bytes()

    # An evaluation of the alias: its run nested under the training run in PostgreSQL, its folder in the bucket.
    result = run_evaluation(EvalJob(model="models:/talon@champion", data=tiny_dataset, format="spades", split="val",
                                    out=s3.uri("evaluations", "champion-val"), workdir=tmp_path / "remote"),
                            lambda src, dataset, online: predict_local(PoseEstimator.from_checkpoint(src.folder),
                                                                       dataset, "gt", online))
    evaluation = store.client().get_run(result.run_id)
    assert evaluation.data.tags["mlflow.parentRunId"] == resumed.run_id
    assert "evaluations/champion-val/summary.json" in _objects(s3.bucket, "evaluations/")
    assert any(k.endswith(f"{result.run_id}/artifacts/evaluation/summary.json") for k in _objects(s3.bucket,
                                                                                                   "mlflow/"))


def test_asha_on_s3_storage_stops_a_clearly_worse_trial_early_and_nests_its_trials_in_postgres(
        ray_head, s3, tracking, tiny_dataset, tmp_path, monkeypatch):
    """A sweep of two trials, one of them at learning rate 0, under ASHA (grace period 1 of 3 epochs), Tune's
    state and the trials' checkpoints in the bucket, MLflow on PostgreSQL, from a relative work folder (as
    `--workdir work` gives; the trials run elsewhere): ASHA stops the trial that cannot learn, the other trains
    its 3 epochs, both runs nest under the sweep's parent and carry their Tune trial, and the best is registered."""
    from ray import tune

    from talon.train.space import load_space
    from talon.train.tune import TRIAL_TAG, Sweep, run_sweep

    monkeypatch.setenv("MLFLOW_TRACKING_URI", tracking.uri)
    monkeypatch.chdir(tmp_path)
    path = tmp_path / "asha.yaml"
    path.write_text(f"name: asha\nbase: tiny_cpu\ndataset: {{root: {tiny_dataset}, format: spades}}\n"
                    "resources: {workers: 1, cpus_per_worker: 1.0}\nmax_concurrent_trials: 1\n"
                    "metric: train/loss_hm\noverrides: {optim.epochs: 3, optim.warmup_epochs: 1}\n"
                    "scheduler: {type: asha, time_attr: epoch, max_t: 3, grace_period: 1, reduction_factor: 2}\n"
                    "param_space:\n  optim.lr: {grid: [1.0e-3, 0.0]}\n")
    out = run_sweep(Sweep(space=load_space(path), workdir=Path("work"), overrides={}, alias="s3best",
                          storage=s3.uri("tune")))
    client = Store.for_workdir(tmp_path).client()
    parent = client.get_run(out["parent_run_id"])
    trials = [client.get_run(r.run_id) for r in out["table"].rows]
    runs = {float(run.data.params["optim.lr"]): run for run in trials}
    epochs = {lr: r.epochs for lr, r in zip(runs, out["table"].rows, strict=True)}
    assert epochs == {0.001: 3, 0.0: epochs[0.0]} and epochs[0.0] < 3
    assert runs[0.001].info.status == "FINISHED" and runs[0.0].info.status == "KILLED"
    assert [m.step for m in client.get_metric_history(runs[0.001].info.run_id, "val/E_P")] == [0, 1, 2]
    tuned = tune.ExperimentAnalysis(s3.uri("tune", "sweep-asha")).trials  # Tune's own, matched by the run tag
    assert {r.data.tags[TRIAL_TAG] for r in runs.values()} == {t.trial_id for t in tuned}
    assert parent.info.status == "FINISHED"
    assert all(r.data.tags["mlflow.parentRunId"] == parent.info.run_id for r in runs.values())
    assert out["best_run_id"] == runs[0.001].info.run_id
    assert client.get_model_version_by_alias("talon", "s3best").run_id == out["best_run_id"]
    keys = _objects(s3.bucket, "tune/")
    assert out["experiment_path"].rstrip("/").endswith("tune/sweep-asha")
    assert any(k.startswith("tune/sweep-asha/") for k in keys), sorted(keys)[:20]  # Tune's experiment state
    name = runs[0.001].info.run_name
    assert f"tune/{name}/epoch_0002/model.pt" in keys  # and the finished trial's checkpoints
    # What the trials write locally lands in the relative work folder, though they run elsewhere: the finished
    # trial's checkpoint copies and curves, and the sweep's report; Ray storage is the bucket alone.
    work = tmp_path / "work"
    assert (work / "checkpoints" / name).is_dir() and (work / "plots" / f"{name}-curves.png").is_file()
    assert (work / "reports" / "asha" / "ablation.md").is_file() and not (work / "ray_results").exists()


def test_a_run_on_rendered_clips_through_a_tracking_outage_loses_and_repeats_no_metric(
        ray_head, reference_run, tracking, tiny_dataset, tmp_path, monkeypatch):
    """The reference job for 3 epochs on clips rendered on the fly (`data.source=render`), its tracking server
    stopped from epoch 0's metrics to epoch 2's checkpoint: every epoch is logged once, with the loop's values.
    Against the reference run on the shards, epoch 0 (the warm-up, the same learning rates) takes as many steps
    and validates on the same fixed shard split, and its training loss differs: every training clip is another,
    newly rendered sequence."""
    monkeypatch.setenv("MLFLOW_TRACKING_URI", tracking.uri)
    job = reference_job(tmp_path, tiny_dataset, "outage", "optim.epochs=3", "data.source=render")
    store, run_id = start_tracking(job)
    outcome: list[TrainOutcome] = []
    runner = threading.Thread(target=lambda: outcome.append(fit(job, store, run_id)))
    runner.start()
    try:
        _wait(lambda: _steps(store, run_id, "val/E_P") == [0], "epoch 0's metrics in MLflow")
        tracking.stop()
        # The other two epochs report while the server is down; their checkpoints still land in Ray storage.
        _wait(lambda: (tmp_path / "ray_results" / "outage" / "epoch_0002" / "model.pt").is_file(),
              "epoch 2's checkpoint")
    finally:
        tracking.start()
        runner.join(timeout=600)
    assert outcome, "the run did not finish"
    assert [row["epoch"] for row in outcome[0].history] == [0, 1, 2]
    for key in KEYS:
        assert _steps(store, run_id, key) == [0, 1, 2], key
    values = [m.value for m in store.client().get_metric_history(run_id, "train/loss")]
    assert values == pytest.approx([row["train/loss"] for row in outcome[0].history], rel=1e-6)
    run = store.client().get_run(run_id)
    assert run.info.status == "FINISHED"

    history, ref = outcome[0].history, reference_run.history[0]
    assert run.data.params["data.source"] == "render"
    assert all(math.isfinite(row["train/loss"]) and row["train/nonfinite_steps"] == 0 for row in history)
    assert all(row["val/frames"] == ref["val/frames"] for row in history)
    assert (history[0]["train/frames_seen"], history[0]["train/lr"]) == (ref["train/frames_seen"], ref["train/lr"])
    assert abs(history[0]["train/loss"] - ref["train/loss"]) > 1e-3 * abs(ref["train/loss"])


def _wait(done, what: str, timeout: float = 300.0) -> None:
    deadline = time.monotonic() + timeout
    while not done():
        if time.monotonic() > deadline:
            raise TimeoutError(f"{what}: not there after {timeout:.0f} s")
        time.sleep(0.5)
