"""Training on the real Ray (2 DDP workers) and MLflow: metrics, checkpoints, a failed run, the job through `ray job
submit`. Exact resume and a killed worker: tests/cluster/test_storage.py."""

from pathlib import Path

import pytest
import torch
from runs import reference_job

from talon.cluster.head import submit
from talon.evaluate.job import EvalJob, predict_local, run_evaluation
from talon.inference import PoseEstimator
from talon.model.checkpoint import CheckpointError, load_model, read_state
from talon.train.driver import fit, start_tracking

pytestmark = pytest.mark.integration
REPO = Path(__file__).resolve().parents[2]


def _predict_local(source, dataset, online):
    return predict_local(PoseEstimator.from_checkpoint(source.folder), dataset, "gt", online)


def test_two_epochs_log_metrics_and_checkpoint_to_an_mlflow_server(reference_run, mlflow_server, tiny_dataset,
                                                                   tmp_path, monkeypatch):
    """The reference run (2 DDP workers, tests/conftest.py) as its MLflow server holds it."""
    monkeypatch.setenv("MLFLOW_TRACKING_URI", mlflow_server.uri)
    outcome, store, run_id = reference_run, reference_run.store, reference_run.run_id
    client = store.client()
    loss = client.get_metric_history(run_id, "train/loss_hm")
    assert [m.step for m in loss] == [0, 1]
    assert loss[1].value < loss[0].value
    for key in ("val/E_P", "val/E_R_deg", "val/E_t_norm", "val/E_P_speedplus", "val/ADD_0.1d", "val/loss_hm"):
        assert [m.step for m in client.get_metric_history(run_id, key)] == [0, 1], key
    run = client.get_run(run_id)
    assert run.data.params["model.adapter.depth"] == "4"
    assert run.data.tags["backbone_weights"] == "builtin:standin-body2"
    assert run.data.params["optim.precision"] == "auto"
    assert run.data.params["optim.precision_resolved"] in {"bf16", "fp32"}
    # frames seen: workers x batch x T frames per step, over the optimiser steps the checkpoint counted (every step
    # applied: no non-finite step in this run)
    assert all(row["train/nonfinite_steps"] == 0 for row in outcome.history)
    seen = [m.value for m in client.get_metric_history(run_id, "train/frames_seen")]
    per_step = (int(run.data.params["train.num_workers"]) * int(run.data.params["train.batch_size"])
                * int(run.data.params["data.clip_len"]))
    assert seen == [seen[0], 2 * seen[0]] and seen[1] == read_state(outcome.latest_checkpoint)[0].step * per_step
    assert run.info.status == "FINISHED"
    names = {a.path for a in client.list_artifacts(run_id, "checkpoint")}
    assert {"checkpoint/model.pt", "checkpoint/config.yaml", "checkpoint/state.json"} <= names
    assert client.get_model_version_by_alias("talon", "champion").run_id == run_id
    model, cfg, keypoints = load_model(outcome.best_checkpoint)
    assert not model.training and cfg.model.adapter.depth == 4 and len(keypoints.names) >= 8
    other = tmp_path / "other-backbone.pth"  # the same architecture, other weights: the heads must refuse it
    torch.save({k: v + 1.0 for k, v in model.backbone.state_dict().items()}, other)
    with pytest.raises(CheckpointError, match=r"backbone .*differs from the one trained with"):
        load_model(outcome.best_checkpoint, {"model.backbone.weights": str(other)})

    # Evaluating the registered model on the validation split with ground-truth crops is the training loop's own
    # validation: the same metrics as the best epoch's, and the evaluation run is nested under the training run.
    result = run_evaluation(EvalJob(model="models:/talon@champion", data=tiny_dataset, format="spades", split="val",
                                    out=tmp_path / "eval", workdir=tmp_path), _predict_local)
    best = next(row for row in outcome.history if row["epoch"] == read_state(outcome.best_checkpoint)[0].epoch)
    for key in ("E_P", "E_R_deg", "E_t_norm"):
        assert result.summary[key] == pytest.approx(best[f"val/{key}"], rel=1e-3), key
    evaluation = client.get_run(result.run_id)
    assert evaluation.data.tags["mlflow.parentRunId"] == run_id and result.summary["training_run_id"] == run_id


def test_a_failed_run_ends_failed(ray_head, tiny_dataset, tmp_path):
    """The only worker dies in epoch 0 and no retry is allowed, so training fails and the run ends FAILED (the
    other endings of an interrupted fit: tests/train/test_interrupted_run.py)."""
    from ray.train import TrainingFailedError

    job = reference_job(tmp_path, tiny_dataset, "fails", "train.num_workers=1", max_failures=0,
                        fault={"epoch": 0, "rank": 0, "marker": str(tmp_path / "killed")})
    store, run_id = start_tracking(job)
    with pytest.raises(TrainingFailedError):
        fit(job, store, run_id)
    assert (tmp_path / "killed").exists()
    assert store.client().get_run(run_id).info.status == "FAILED"


def test_train_job_smoke_test_through_ray_job_submit(ray_head, tiny_dataset, tmp_path, capfd):
    """The job's entry point on the cluster, its overrides after `--smoke-test`'s (one epoch on one worker here:
    DDP and a second epoch have their tests above), on the session's dataset (`--smoke-test` without `--data`
    generates the embedded one: tests/test_errors.py's SIGTERM test)."""
    status = submit(ray_head.dashboard, REPO, ["python", "ray_jobs/train.py", "--smoke-test", "--data",
                                               str(tiny_dataset), "--workdir", str(tmp_path / "work"),
                                               "optim.epochs=1", "optim.warmup_epochs=0", "train.num_workers=1"])
    out = capfd.readouterr().out
    assert status == 0, out[-3000:]
    assert "epoch 0:" in out and "epoch 1:" not in out and "MLflow store: sqlite:///" in out
    assert (tmp_path / "work" / "mlflow.db").is_file()
