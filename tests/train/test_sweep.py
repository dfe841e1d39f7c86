"""Sweeps on the real Ray Tune and MLflow: the demo (smoke sweep through `ray job submit`, evaluation), ASHA,
driver kill + resume."""

import csv
import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from services import run_to_end

from talon.tracking.runs import Store, find_run

pytestmark = pytest.mark.integration
REPO = Path(__file__).resolve().parents[2]
BIN = Path(sys.executable).parent


def _children(store: Store, parent: str):
    exp = store.client().get_experiment_by_name("talon")
    return store.client().search_runs([exp.experiment_id], filter_string=f"tags.`mlflow.parentRunId` = '{parent}'")


def _parent(store: Store, name: str) -> str:
    return find_run(store, store.client().get_experiment_by_name("talon").experiment_id, f"sweep/{name}")


def _space(tmp_path: Path, name: str, body: str) -> Path:
    path = tmp_path / f"{name}.yaml"
    path.write_text(f"name: {name}\nbase: tiny_cpu\ndataset: {{root: null, format: spades, synthetic: smoke}}\n"
                    f"resources: {{workers: 1, cpus_per_worker: 1.0}}\nmax_concurrent_trials: 1\n{body}")
    return path


# Longer than the suite's 600 s: the demo took 182 s on 2 cores, and over 600 s in a session where the same
# machine ran every Ray test about 3x slower. Past 1000 s the demo is stopped with SIGTERM, so that it stops
# its own Ray head (pytest's own timeout, at 1200 s, would leave the head running).
@pytest.mark.timeout(1200)
def test_the_demo_smoke_test_end_to_end(tmp_path):
    """`talon demo --smoke-test`: its own local Ray head, the smoke sweep through `ray job submit`, the ablation
    table in MLflow, the champion alias, and the champion's evaluation on the test split."""
    work = tmp_path / "work"
    done = run_to_end([str(BIN / "talon"), "demo", "--smoke-test", "--workdir", str(work)], timeout=1000, cwd=REPO)
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
    assert "| Trial | Injection | N_ad | Token | Crop |" in done.stdout
    assert len(re.findall(r"epoch 0: train/loss=", done.stdout + done.stderr)) == 2  # once per trial, not twice
    store = Store.for_workdir(work)
    parent = _parent(store, "smoke")
    children = _children(store, parent)
    assert len(children) == 2 and {c.data.params["model.adapter.placement"] for c in children} == {"pre_mhsa", "none"}
    with open(work / "reports" / "smoke" / "ablation.csv") as fh:
        rows = {r["run_id"]: r for r in csv.DictReader(fh)}
    for child in children:
        history = store.client().get_metric_history(child.info.run_id, "val/E_P")
        best = min(history, key=lambda m: m.value)
        assert float(rows[child.info.run_id]["E_P"]) == pytest.approx(best.value, abs=5e-5)
        assert int(rows[child.info.run_id]["best epoch"]) == best.step
    artifacts = {a.path for a in store.client().list_artifacts(parent, "report")}
    assert {"report/ablation.md", "report/ablation.csv", "report/curves.png", "report/ablation.json"} <= artifacts
    version = store.client().get_model_version_by_alias("talon", "champion")
    assert version.run_id in rows
    summary = json.loads((work / "evaluations" / "champion-test" / "summary.json").read_text())
    assert summary["split"] == "test" and summary["model"] == "models:/talon@champion" and summary["frames"] > 0
    assert summary["model_version"] == str(version.version)


def test_asha_stops_a_clearly_worse_trial_early(ray_head, tmp_path, monkeypatch):
    from ray import tune

    from talon.train.space import load_space
    from talon.train.tune import TRIAL_TAG, Sweep, run_sweep

    monkeypatch.chdir(tmp_path)  # a relative work folder, as `--workdir work` gives: trials run elsewhere

    space = load_space(_space(tmp_path, "asha", (
        "metric: train/loss_hm\noverrides: {optim.epochs: 4, optim.warmup_epochs: 1}\n"
        "scheduler: {type: asha, time_attr: epoch, max_t: 4, grace_period: 1, reduction_factor: 2}\n"
        "param_space:\n  optim.lr: {grid: [1.0e-3, 0.0]}\n")))
    out = run_sweep(Sweep(space=space, workdir=Path("work"), overrides={}))
    client = Store.for_workdir(tmp_path / "work").client()
    runs = {float(client.get_run(r.run_id).data.params["optim.lr"]): client.get_run(r.run_id) for r in
            out["table"].rows}
    epochs = {lr: r.epochs for lr, r in zip(runs, out["table"].rows, strict=True)}
    assert epochs == {0.001: 4, 0.0: epochs[0.0]} and epochs[0.0] < 4
    assert runs[0.001].info.status == "FINISHED" and runs[0.0].info.status == "KILLED"
    tuned = tune.ExperimentAnalysis(out["experiment_path"]).trials  # Tune's own trials, matched by the run tag
    assert {r.data.tags[TRIAL_TAG] for r in runs.values()} == {t.trial_id for t in tuned}
    assert out["best_run_id"] == runs[0.001].info.run_id


def test_killed_sweep_driver_resumes_without_rerunning_finished_trials(ray_head, tmp_path):
    # One epoch a trial: a finished trial's metrics staying as they were is what shows it was not run again.
    space = _space(tmp_path, "resume", "overrides: {optim.epochs: 1, optim.warmup_epochs: 0}\nscheduler: {type: fifo}\n"
                                       "param_space:\n  model.adapter.depth: {grid: [1, 2]}\n")
    work = tmp_path / "work"
    cmd = [sys.executable, "ray_jobs/sweep.py", "--space", str(space), "--workdir", str(work)]
    env = {**os.environ, "RAY_ADDRESS": ray_head.address}
    proc = subprocess.Popen(cmd, cwd=REPO, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                            start_new_session=True)
    store = Store.for_workdir(work)
    deadline = time.monotonic() + 600
    first = None
    while time.monotonic() < deadline and first is None:
        time.sleep(2)
        # The driver creates the MLflow store before it generates data: touching the store earlier would race
        # its schema migration.
        parent = (work / "data").exists() and _parent(store, "resume")
        finished = [c for c in _children(store, parent) if c.info.status == "FINISHED"] if parent else []
        first = finished[0] if finished else None
    assert first is not None, "no trial finished in time"
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait(timeout=60)
    steps_before = [m.step for m in store.client().get_metric_history(first.info.run_id, "val/E_P")]
    done = subprocess.run([*cmd, "--resume"], cwd=REPO, env=env, capture_output=True, text=True, timeout=1200)
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
    children = _children(store, _parent(store, "resume"))
    assert sorted(c.data.params["model.adapter.depth"] for c in children) == ["1", "2"]
    assert all(c.info.status == "FINISHED" for c in children)
    assert [m.step for m in store.client().get_metric_history(first.info.run_id, "val/E_P")] == steps_before == [0]
