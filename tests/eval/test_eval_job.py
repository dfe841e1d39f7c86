"""The evaluation job: output files, plots, the MLflow run linked to its training run, refused inputs."""

from __future__ import annotations

import csv
import dataclasses
import json
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest
from oracle import Oracle

from talon.cli.errors import InputError
from talon.config.schema import load_config
from talon.data.formats import read_dataset
from talon.data.formats.base import KeypointModel
from talon.evaluate.job import EvalJob, EvaluationError, check_keypoints, run_evaluation
from talon.evaluate.predict import CropSpec, predict_sequence
from talon.evaluate.results import CSV_COLUMNS
from talon.inference.source import random_init_checkpoint
from talon.model.checkpoint import read_keypoints, write_tracking
from talon.tracking.runs import Store, children, ensure_experiment, ensure_run

CFG = load_config("tiny_cpu")


def oracle_predict(source, dataset, online=False):
    points = dataset.keypoints.points
    return [predict_sequence(s, Oracle(s, points), CropSpec.of(CFG.data), CFG.data.clip_len, points, "gt")
            for s in dataset.sequences]


@pytest.fixture(scope="module")
def trained(tiny_dataset, tmp_path_factory):
    """A checkpoint of the tiny preset for the tiny dataset's keypoints whose training run is in `work`'s store."""
    work = tmp_path_factory.mktemp("eval-work")
    keypoints = KeypointModel.from_json(tiny_dataset / "keypoints.json")
    folder = random_init_checkpoint(work / "checkpoint", CFG, keypoints)
    store = Store.for_workdir(work)
    run_id = ensure_run(store, ensure_experiment(store, "talon"), "tiny-train")
    write_tracking(folder, store.tracking_uri, run_id)
    return work, folder, run_id


def _is_drawn_png(path: Path) -> bool:
    image = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if image is None or min(image.shape[:2]) < 200:
        return False
    colours = np.unique(image.reshape(-1, 3) // 16, axis=0)
    return float(image.std()) > 10.0 and len(colours) > 20


def test_the_outputs_of_an_exact_evaluation(trained, tiny_dataset):
    work, folder, run_id = trained
    job = EvalJob(model=str(folder), data=tiny_dataset, format="spades", split="train", out=work / "eval",
                  workdir=work)
    result = run_evaluation(job, oracle_predict)

    with (result.out / "per_frame.csv").open() as fh:
        rows = list(csv.reader(fh))
    assert tuple(rows[0][:len(CSV_COLUMNS)]) == CSV_COLUMNS
    assert len(rows) - 1 == result.summary["frames"] > 0
    body = [dict(zip(rows[0], r, strict=True)) for r in rows[1:]]
    assert all(r["pnp_ok"] == "1" and float(r["E_R_deg"]) < 1e-4 for r in body)
    assert float(body[0]["tz"]) == pytest.approx(float(body[0]["tz_gt"]), rel=1e-6)

    saved = json.loads((result.out / "summary.json").read_text())
    assert saved["ADD_0.1d"] == 1.0 and saved["failures"] == 0 and saved["E_P"] < 1e-6
    assert saved["training_run_id"] == run_id and saved["crop"] == "gt"
    assert set(saved["per_sequence"]) == {r["sequence"] for r in body}
    markdown = (result.out / "summary.md").read_text()
    assert "| E_P | 0.0000 | 0.0000 |" in markdown and "| ADD-0.1d | overall | near | medium | far |" in markdown

    plots = sorted((result.out / "plots").glob("*.png"))
    names = {p.name for p in plots}
    assert {"qualitative.png", "error_vs_distance.png"} <= names
    assert sum(n.startswith("trajectory_") for n in names) == len(saved["per_sequence"])
    assert all(_is_drawn_png(p) for p in plots), [p.name for p in plots if not _is_drawn_png(p)]

    store = Store.for_workdir(work)
    client = store.client()
    training = client.get_run(run_id)
    runs = children(store, training.info.experiment_id, run_id)
    assert [r.info.run_id for r in runs] == [result.run_id]
    run = runs[0]
    assert run.info.status == "FINISHED" and run.data.tags["talon.training_run_id"] == run_id
    assert run.data.metrics["train/ADD_0.1d"] == 1.0 and run.data.metrics["train/E_R_deg"] < 1e-4
    logged = {a.path for a in client.list_artifacts(result.run_id, "evaluation")}
    assert {"evaluation/per_frame.csv", "evaluation/summary.json", "evaluation/plots"} <= logged


def test_a_blank_plot_is_not_taken_for_a_drawn_one(tmp_path):
    cv2.imwrite(str(tmp_path / "blank.png"), np.full((400, 600, 3), 255, np.uint8))
    assert not _is_drawn_png(tmp_path / "blank.png")


def test_a_folder_that_is_not_an_evaluation_is_never_replaced(trained, tiny_dataset, tmp_path):
    work, folder, _ = trained
    (tmp_path / "notes.txt").write_text("mine")
    job = EvalJob(model=str(folder), data=tiny_dataset, format="spades", split="val", out=tmp_path, workdir=work,
                  mlflow=False)
    with pytest.raises(InputError, match="holds notes.txt and is not an earlier output of `talon evaluate`"):
        run_evaluation(job, oracle_predict)
    assert [p.name for p in tmp_path.iterdir()] == ["notes.txt"]


def test_another_keypoint_model_is_an_error_that_says_so(trained, tiny_dataset, tmp_path):
    work, folder, _ = trained
    other = tmp_path / "other"
    shutil.copytree(tiny_dataset, other)
    keypoints = json.loads((other / "keypoints.json").read_text())
    keypoints["keypoints_3d"][0][0] += 0.05
    (other / "keypoints.json").write_text(json.dumps(keypoints))
    job = EvalJob(model=str(folder), data=other, format="spades", split="val", out=tmp_path / "eval", workdir=work)
    with pytest.raises(EvaluationError, match="keypoint model mismatch.*differ from those the model .* was trained"):
        run_evaluation(job, oracle_predict)
    assert not (tmp_path / "eval").exists()
    dataset = read_dataset(tiny_dataset, "spades", "val")
    fewer = KeypointModel(points=dataset.keypoints.points[:-1], names=dataset.keypoints.names[:-1],
                          diameter=dataset.keypoints.diameter)
    with pytest.raises(EvaluationError, match=r"has 13 keypoints, the model M was trained with 14"):
        check_keypoints(read_keypoints(folder), dataclasses.replace(dataset, keypoints=fewer), "M")


def test_an_unknown_crop_mode_names_the_flag(trained, tiny_dataset):
    with pytest.raises(EvaluationError, match="--crop 'bbox'"):
        EvalJob(model=str(trained[1]), data=tiny_dataset, format="spades", split="val", crop="bbox")


def first_frame_fails(source, dataset, online=False):
    """Ground truth, except that every sequence's frame 0 gets all keypoints on one point (PnP fails)."""
    points = dataset.keypoints.points

    def failing(oracle: Oracle):
        def keypoints(frames, crops):
            out = oracle(frames, crops)
            out.coords[[i for i, f in enumerate(frames) if f == 0]] = 0.0
            return out
        return keypoints

    return [predict_sequence(s, failing(Oracle(s, points)), CropSpec.of(CFG.data), CFG.data.clip_len, points, "gt")
            for s in dataset.sequences]


def test_failed_frames_have_empty_pose_cells_and_count_as_the_worst_pose(trained, tiny_dataset):
    work, folder, _ = trained
    job = EvalJob(model=str(folder), data=tiny_dataset, format="spades", split="train", out=work / "failing",
                  workdir=work, mlflow=False)
    first = run_evaluation(job, oracle_predict)
    result = run_evaluation(job, first_frame_fails)  # replaces the earlier evaluation in the same folder
    assert result.out == first.out and result.summary["failures"] == result.summary["sequences"]
    assert not [p for p in result.out.parent.iterdir() if p.name.startswith(".failing")]  # no temporary left
    with (result.out / "per_frame.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    failed = [r for r in rows if r["frame"] == "0"]
    assert failed and all(r["pnp_ok"] == "0" for r in failed)
    assert all(r[c] == "" for r in failed for c in ("qx", "qy", "qz", "qw", "tx", "ty", "tz", "ADD", "reprojection_px"))
    assert all(float(r["E_R_deg"]) == 180.0 and float(r["E_t_norm"]) == 1.0 for r in failed)
    assert all(r["pnp_ok"] == "1" for r in rows if r["frame"] != "0")
    n = len(rows)
    assert result.summary["ADD_0.1d"] == pytest.approx((n - len(failed)) / n)


def test_a_model_uri_the_registry_does_not_have_is_named(trained, tiny_dataset):
    work, _, _ = trained
    job = EvalJob(model="models:/talon@nowhere", data=tiny_dataset, format="spades", split="val", workdir=work)
    with pytest.raises(ValueError, match="model 'models:/talon@nowhere' in the registry of sqlite"):
        run_evaluation(job, oracle_predict)


def test_ray_actors_load_the_version_the_driver_resolved_not_the_alias(tmp_path):
    """An alias may move while actors start; they are given `models:/<name>/<version>` (or an absolute folder)."""
    from talon.evaluate.distributed import actor_model
    from talon.inference.source import ModelSource

    job = EvalJob(model="models:/talon@champion", data=tmp_path, format="spades", split="test")
    source = ModelSource(uri=job.model, folder=tmp_path / "cache", name="talon", version="7")
    assert actor_model(job, source) == "models:/talon/7"
    (tmp_path / "ckpt").mkdir()
    local = EvalJob(model="ckpt", data=tmp_path, format="spades", split="test")
    folder = ModelSource(uri="ckpt", folder=tmp_path / "ckpt", name="ckpt", version=None)
    with pytest.MonkeyPatch.context() as mp:
        mp.chdir(tmp_path)
        assert actor_model(local, folder) == str(tmp_path / "ckpt")


def test_an_unreadable_frame_is_counted_and_reported_not_scored(trained, tiny_dataset, tmp_path):
    from talon.evaluate.job import predict_local
    from talon.inference import PoseEstimator

    work, folder, _ = trained
    data = tmp_path / "data"
    shutil.copytree(tiny_dataset, data)
    dataset = read_dataset(data, "spades", "val")
    bad = dataset.sequences[0].frames[3].image
    bad.write_bytes(bad.read_bytes()[:2000])  # truncated: OpenCV would decode a half-grey frame
    job = EvalJob(model=str(folder), data=data, format="spades", split="val", out=tmp_path / "eval", workdir=work,
                  mlflow=False)
    with pytest.warns(UserWarning, match=rf"unreadable frame, counted as a failure: {bad}: cannot decode image"):
        result = run_evaluation(job, lambda source, ds, online: predict_local(
            PoseEstimator.from_checkpoint(source.folder), ds, "gt", online))
    assert result.summary["unreadable"] == 1 and result.summary["unreadable_frames"] == [str(bad)]
    rows = list(csv.DictReader((result.out / "per_frame.csv").open()))
    row = next(r for r in rows if r["image"] == str(bad))
    assert row["pnp_ok"] == "0" and row["qx"] == "" and float(row["E_R_deg"]) == 180.0
    assert "1 of them unreadable" in (result.out / "summary.md").read_text()


def test_mode_both_writes_each_mode_and_reports_online_minus_offline(trained, tiny_dataset):
    # Offline predictions from the ground truth, online ones with every sequence's first frame failed: the
    # difference is known without running a model (one failure per sequence; ADD-0.1d falls by 1/n per failure).
    work, folder, _ = trained
    job = EvalJob(model=str(folder), data=tiny_dataset, format="spades", split="train", out=work / "both",
                  workdir=work, mode="both")
    result = run_evaluation(job, lambda source, ds, online: (first_frame_fails if online else oracle_predict)(
        source, ds))
    s = result.summary
    assert s["mode"] == "offline" and s["online"]["mode"] == "online"
    assert s["failures"] == 0 and s["online"]["failures"] == s["sequences"]
    assert s["online_minus_offline"]["failures"] == s["sequences"]
    n = s["frames"]
    assert s["online_minus_offline"]["ADD_0.1d"] == pytest.approx(-s["sequences"] / n)
    online = json.loads((result.out / "online" / "summary.json").read_text())
    assert online["failures"] == s["sequences"] and (result.out / "online" / "per_frame.csv").is_file()
    assert "| failures | 0 | " in (result.out / "summary.md").read_text()
    metrics = Store.for_workdir(work).client().get_run(result.run_id).data.metrics
    assert metrics["train/online/failures"] == s["sequences"]
    assert metrics["train/online_minus_offline/failures"] == s["sequences"]
    assert metrics["train/failures"] == 0


def test_online_evaluation_crops_each_frame_at_its_true_box(trained, tiny_dataset):
    from talon.evaluate.job import predict_local
    from talon.geometry.crop import crop_from_bbox
    from talon.inference import PoseEstimator

    _, folder, _ = trained
    estimator = PoseEstimator.from_checkpoint(folder)
    dataset = read_dataset(tiny_dataset, "spades", "val")
    predictions = list(predict_local(estimator, dataset, "gt", online=True))
    for sequence, prediction in zip(dataset.sequences, predictions, strict=True):
        assert len(prediction.ok) == len(sequence.frames)
        for frame, crop in zip(sequence.frames, prediction.crops, strict=True):
            np.testing.assert_allclose(crop, crop_from_bbox(frame.bbox, 128, 0.15).to_array())
