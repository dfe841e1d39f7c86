"""The demo on the real Ray Tune and MLflow: its smoke sweep through `ray job submit`, evaluation, and its resume
after a stop. ASHA has its test with the sweep on cluster storage (tests/cluster/test_storage.py)."""

import contextlib
import csv
import json
import os
import re
import signal
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import pytest
from services import run_to_end

from talon.tracking.runs import Store, find_run
from talon.train.sweep_cli import SMOKE_EPOCHS

pytestmark = pytest.mark.integration
REPO = Path(__file__).resolve().parents[2]
BIN = Path(sys.executable).parent


def _children(store: Store, parent: str):
    exp = store.client().get_experiment_by_name("talon")
    return store.client().search_runs([exp.experiment_id], filter_string=f"tags.`mlflow.parentRunId` = '{parent}'")


def _parent(store: Store, name: str) -> str:
    return find_run(store, store.client().get_experiment_by_name("talon").experiment_id, f"sweep/{name}")


# Two demos, each longer than the suite's 600 s on a loaded machine: the demo took 146 s alone on 2 cores and over
# 600 s in a session where the same machine ran every Ray test about 3x slower. A demo still running after its
# deadline is stopped with SIGTERM, so that it stops its own Ray head (pytest's own timeout would leave it running).
@pytest.mark.timeout(2400)
def test_the_demo_smoke_test_end_to_end_and_its_rerun_after_a_stop(tmp_path):
    """`talon demo --smoke-test`, stopped with SIGTERM once its first trial finished, then run again in the same
    work folder, as a user would after Ctrl-C: the first run stops its own Ray head and says so; the second
    finishes the sweep without training the finished trial again (its metrics stay as they were), and gives the
    ablation table in MLflow, the champion alias and the champion's evaluation on the test split."""
    work = tmp_path / "work"
    cmd = [str(BIN / "talon"), "demo", "--smoke-test", "--workdir", str(work)]
    log = tmp_path / "first.log"
    with open(log, "w") as out:
        proc = subprocess.Popen(cmd, cwd=REPO, stdout=out, stderr=subprocess.STDOUT, text=True,
                                start_new_session=True)
        deadline = time.monotonic() + 900
        while proc.poll() is None and time.monotonic() < deadline and not re.search(
                r"Trial (\S+) completed after", log.read_text()):
            time.sleep(1)
        proc.send_signal(signal.SIGTERM)  # the demo's job streams on; Tune wrote the finished trial's state
        try:
            proc.wait(timeout=120)
        finally:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(proc.pid, signal.SIGKILL)  # whatever the stop left behind, so the test fails cleanly
    first = log.read_text()
    finished = re.search(r"Trial (\S+) completed after", first)
    assert finished is not None, first[-3000:]
    assert proc.returncode != 0 and "talon demo: stopped (SIGTERM)" in first, first[-3000:]
    head = re.search(r"local Ray head: dashboard (http://\S+);", first).group(1)
    with pytest.raises(OSError):  # the stopped demo stopped its head
        urllib.request.urlopen(head, timeout=5)
    store = Store.for_workdir(work)
    (done_run,) = [c for c in _children(store, _parent(store, "smoke")) if c.info.status == "FINISHED"]
    steps_before = [m.step for m in store.client().get_metric_history(done_run.info.run_id, "val/E_P")]

    done = run_to_end(cmd, timeout=900, cwd=REPO)
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
    second = done.stdout + done.stderr
    # Tune restarts the finished trial when it stopped before saving that trial's end; the trial then finds its
    # finished run and trains nothing
    assert f"Trial {finished.group(1)} started" not in second or "kept, not trained again" in second
    assert [m.step for m in store.client().get_metric_history(done_run.info.run_id, "val/E_P")] == steps_before
    assert steps_before == list(range(SMOKE_EPOCHS))
    assert "| Trial | Injection | N_ad | Token | Crop |" in done.stdout
    # once per trial over both runs, not twice: the finished trial in the first, the other in the second
    assert len(re.findall(r"epoch 0: train/loss=", first + second)) == 2
    parent = _parent(store, "smoke")
    children = _children(store, parent)
    assert len(children) == 2 and {c.data.params["model.adapter.placement"] for c in children} == {"pre_mhsa", "none"}
    assert all(c.info.status == "FINISHED" for c in children)
    with open(work / "reports" / "smoke" / "ablation.csv") as fh:
        rows = {r["run_id"]: r for r in csv.DictReader(fh)}
    for child in children:
        history = store.client().get_metric_history(child.info.run_id, "val/E_P")
        best = min(history, key=lambda m: m.value)
        assert float(rows[child.info.run_id]["E_P"]) == pytest.approx(best.value, abs=5e-5)
        assert int(rows[child.info.run_id]["best epoch"]) == best.step
    artifacts = {a.path for a in store.client().list_artifacts(parent, "report")}
    assert {"report/ablation.md", "report/ablation.csv", "report/curves.png", "report/learning_curves.png",
            "report/ablation.json"} <= artifacts
    version = store.client().get_model_version_by_alias("talon", "champion")
    assert version.run_id in rows
    summary = json.loads((work / "evaluations" / "champion-test" / "summary.json").read_text())
    assert summary["split"] == "test" and summary["model"] == "models:/talon@champion" and summary["frames"] > 0
    assert summary["model_version"] == str(version.version)
