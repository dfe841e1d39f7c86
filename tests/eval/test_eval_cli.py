"""`talon evaluate` in process and `ray_jobs/evaluate.py` through `ray job submit` give the same results; a
dataset with another camera is evaluated without retraining."""

from __future__ import annotations

import csv
import json
import re
import subprocess
from pathlib import Path

import numpy as np
import pytest

from talon.cli.main import main as talon_main
from talon.cluster.head import BIN, ray_env
from talon.data.formats import read_dataset
from talon.data.synthetic import SynthConfig, generate
from talon.storage.files import LEDGER
from talon.tracking.runs import Store

REPO = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def model(sharp_checkpoint) -> Path:
    return sharp_checkpoint


def _frames(out: Path) -> list[dict[str, str]]:
    with (out / "per_frame.csv").open() as fh:
        return list(csv.DictReader(fh))


def test_ray_job_and_in_process_evaluation_agree(ray_head, model, tiny_dataset, tmp_path):
    common = ["--model", str(model), "--data", str(tiny_dataset), "--format", "spades", "--split", "train",
              "--crop", "tracking"]
    assert talon_main(["evaluate", *common, "--out", str(tmp_path / "local"), "--workdir", str(tmp_path / "w")]) == 0
    cmd = [str(BIN / "ray"), "job", "submit", "--address", ray_head.dashboard, "--working-dir", str(REPO), "--",
           "python", "ray_jobs/evaluate.py", *common, "--out", str(tmp_path / "ray"), "--workdir",
           str(tmp_path / "w-ray"), "--actors", "2", "--cpus-per-actor", "1"]
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=600, cwd=REPO, env=ray_env())
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
    assert "| ADD-0.1d | overall | near | medium | far |" in done.stdout

    local, remote = (json.loads((tmp_path / name / "summary.json").read_text()) for name in ("local", "ray"))
    assert local["failures"] < local["frames"]  # real poses, not all worst-pose placeholders
    for key in ("frames", "failures", "E_t_norm", "E_R_deg", "E_P", "E_P_speedplus", "ADD_0.1d", "E_R_deg_median"):
        assert remote[key] == pytest.approx(local[key], rel=1e-6, abs=1e-9), key
    assert remote["per_sequence"].keys() == local["per_sequence"].keys()
    rows = {name: _frames(tmp_path / name) for name in ("local", "ray")}
    assert [(r["sequence"], r["frame"]) for r in rows["ray"]] == [(r["sequence"], r["frame"]) for r in rows["local"]]
    assert [r["pnp_ok"] for r in rows["ray"]] == [r["pnp_ok"] for r in rows["local"]]


def test_a_dataset_with_another_camera_is_evaluated_with_its_own_camera(model, tmp_path, capsys):
    other = tmp_path / "other"
    generate(other, SynthConfig(format="spades", sequences=2, frames=10, width=256, height=192, focal=210.0, seed=11,
                                earth_rate=1.0, star_density=2000.0))
    out = tmp_path / "eval"
    assert talon_main(["evaluate", "--model", str(model), "--data", str(other), "--split", "train", "--out", str(out),
                       "--workdir", str(tmp_path / "w"), "--crop", "full"]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["frames"] == read_dataset(other, "spades", "train").num_frames > 0 and summary["crop"] == "full"
    rows = _frames(out)
    assert rows and all(r["image"].startswith(str(other)) for r in rows)
    assert "per-frame CSV, summary and plots" in capsys.readouterr().out


def test_the_read_out_is_chosen_recorded_and_changes_the_keypoints(model, tiny_dataset, tmp_path, capsys):
    """An untrained model's maps are flat and many-peaked: DSNT's expectation puts every keypoint near the crop's
    centre (the box centre, crop `gt`), the peak read-out at one of the peaks, farther out."""
    boxes = np.stack([f.bbox for s in read_dataset(tiny_dataset, "spades", "train").sequences for f in s.frames])
    centres = (boxes[:, :2] + boxes[:, 2:]) / 2  # (F, 2)
    spread = {}
    for readout in ("expectation", "peak"):
        out = tmp_path / readout
        assert talon_main(["evaluate", "--model", str(model), "--data", str(tiny_dataset), "--split", "train",
                           "--out", str(out), "--workdir", str(tmp_path / "w"), "--readout", readout]) == 0
        summary = json.loads((out / "summary.json").read_text())
        assert summary["readout"] == readout and f"read-out `{readout}`" in (out / "summary.md").read_text()
        run_id = re.search(r"MLflow evaluation run (\w+)", capsys.readouterr().out).group(1)
        assert Store.for_workdir(tmp_path / "w").client().get_run(run_id).data.params["readout"] == readout
        keypoints = np.load(out / "predictions.npz")["keypoints_px"]  # (F, K, 2)
        spread[readout] = float(np.median(np.linalg.norm(keypoints - centres[:, None], axis=-1)))
    assert spread["peak"] > 1.5 * spread["expectation"], spread


def test_an_evaluation_to_an_s3_uri_uploads_the_folder_it_wrote(model, tiny_dataset, tmp_path, s3, capsys):
    """`--out s3://...` (the session's moto server): every file of the local evaluation folder is uploaded, an
    earlier evaluation there is replaced without leftovers, and a prefix holding other files is refused."""
    import boto3

    client = boto3.client("s3")
    uri = s3.uri("evaluations", "sharp")
    earlier = {"command": "talon evaluate", "entries": ["plots", "plots/stale.png", "summary.json"]}
    client.put_object(Bucket=s3.bucket, Key=f"evaluations/sharp/{LEDGER}", Body=json.dumps(earlier).encode())
    client.put_object(Bucket=s3.bucket, Key="evaluations/sharp/summary.json", Body=b"{}")  # an earlier one
    client.put_object(Bucket=s3.bucket, Key="evaluations/sharp/plots/stale.png", Body=b"old")
    args = ["evaluate", "--model", str(model), "--data", str(tiny_dataset), "--split", "val", "--out", uri,
            "--workdir", str(tmp_path / "w"), "--no-mlflow"]
    assert talon_main(args) == 0
    local = Path(capsys.readouterr().out.split("per-frame CSV, summary and plots: ")[1].split(", uploaded to ")[0])
    files = sorted(p.relative_to(local).as_posix() for p in local.rglob("*") if p.is_file())
    assert {"summary.json", "per_frame.csv", "predictions.npz"} <= set(files)
    pages = client.get_paginator("list_objects_v2").paginate(Bucket=s3.bucket, Prefix="evaluations/sharp/")
    keys = sorted(o["Key"].removeprefix("evaluations/sharp/") for page in pages for o in page.get("Contents", [])
                  if not o["Key"].endswith("/"))  # pyarrow writes empty folder markers too
    assert keys == files
    body = client.get_object(Bucket=s3.bucket, Key="evaluations/sharp/summary.json")["Body"].read()
    assert json.loads(body) == json.loads((local / "summary.json").read_text())

    client.put_object(Bucket=s3.bucket, Key="evaluations/other/notes.txt", Body=b"keep me")
    assert talon_main([*args[:-4], s3.uri("evaluations", "other"), *args[-3:]]) == 2
    assert "--out s3://talon-test/evaluations/other: holds notes.txt, which `talon evaluate` did not write" in (
        capsys.readouterr().err)
