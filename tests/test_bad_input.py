"""Bad input on every verb: exit status 2, one line `talon <verb>: error: ...` naming the input, no traceback;
and no verb that writes a folder (or a file) deletes what a user keeps there, with or without `--overwrite`.

The table runs in process (`talon.cli.main.main`): every case fails before Ray, Serve or a model starts. Two cases
run the console script, for the exact stderr of a real process, and one goes through `ray job submit`."""

from __future__ import annotations

import json
import os
import re
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest

from talon.cli.main import main as talon_main
from talon.storage.files import LEDGER

REPO = Path(__file__).resolve().parents[1]
TALON = str(Path(sys.executable).parent / "talon")
NOWHERE = "/nonexistent-talon"
DEAD = "http://127.0.0.1:9"  # the discard port: nothing listens there
NO_MLFLOW = {"MLFLOW_TRACKING_URI": DEAD}
NO_S3 = {"AWS_ENDPOINT_URL": DEAD, "AWS_ACCESS_KEY_ID": "x", "AWS_SECRET_ACCESS_KEY": "y"}
NO_ENDPOINT = {"AWS_ENDPOINT_URL": None}  # the case: AWS's own endpoint, which this machine cannot reach


@dataclass(frozen=True)
class Case:
    """`talon <argv>` with `env` set; stderr's last line must name the input: hold `fragment`. Both are format
    strings over `Places`' fields."""

    kind: str  # "missing path", "wrong value" or "wrong service"
    argv: tuple[str, ...]
    fragment: str
    env: tuple[tuple[str, str | None], ...] = ()  # None: unset


def case(kind: str, argv: str, fragment: str, env: dict[str, str | None] | None = None) -> Case:
    return Case(kind, tuple(argv.split()), fragment, tuple((env or {}).items()))


CASES: dict[str, list[Case]] = {
    "synth": [
        case("missing path", "synth --out {file}/data", "--out {file}/data: {file} is not a folder"),
        case("wrong value", "synth --out {tmp}/s --frames 0", "frames"),
        case("wrong value", "synth --out {tmp}/s --sequences many", "argument --sequences: invalid int value"),
        case("wrong value", "synth --out {user} --frames 2", "--out {user}: exists and is not empty; pass --overwrite"),
        case("missing path", f"synth --out {{tmp}}/s --mesh {NOWHERE}.obj", f"{NOWHERE}.obj: no such mesh file"),
        case("wrong value", "synth --out {tmp}/s --mesh {file}", "{file}"),
        case("wrong value", "synth --out {tmp}/s --mesh {mesh} --scale -1", "scale"),
    ],
    "inspect": [
        case("missing path", f"inspect --data {NOWHERE} --format spades", NOWHERE),
        case("wrong value", "inspect --data {data} --format coco", "argument --format: invalid choice: 'coco'"),
        case("wrong value", "inspect --data {data} --format spades --split nope", "nope"),
        case("wrong value", "inspect --data {file} --format spark", "{file}"),
    ],
    "shard": [
        case("missing path", f"shard --data {NOWHERE} --format spades --out {{tmp}}/sh", NOWHERE),
        case("wrong value", "shard --data {data} --format spades --out {tmp}/sh --size big",
             "argument --size: invalid int value"),
        case("wrong service", "shard --data {data} --format spades --split val --out s3://no-such-bucket-talon/sh",
             "s3://no-such-bucket-talon/sh", NO_S3),
        case("wrong value", "shard --data {data} --format spades --split val --out {user}", "holds thesis.tex"),
    ],
    "params": [
        case("missing path", f"params --config {NOWHERE}.yaml", NOWHERE),
        case("wrong value", "params --config tiny_cpu --keypoints some", "argument --keypoints: invalid int value"),
        case("wrong value", "params --config tiny_cpu model.adapter.nope=1", "model.adapter.nope"),
        case("wrong value", "params --config tiny_cpu optim.epochs=many", "optim.epochs"),
    ],
    "train": [
        case("missing path", f"train --config tiny_cpu --data {NOWHERE}", f"--data {NOWHERE}: no such dataset folder"),
        case("wrong value", "train --config tiny_cpu optim.epochs=many --data {data}", "optim.epochs"),
        case("wrong service", "train --config tiny_cpu --data {data} --storage s3://no-such-bucket-talon/x",
             "--storage s3://no-such-bucket-talon/x: cannot reach this storage", NO_S3),
        case("wrong service", "train --config tiny_cpu --data {data} --storage s3://no-such-bucket-talon/x",
             "--storage s3://no-such-bucket-talon/x: cannot", NO_ENDPOINT),
        case("wrong service", "train --config tiny_cpu --storage nosuchfs://x/y --data {data}", "nosuchfs://x/y"),
        case("wrong service", "train --config tiny_cpu --data {data}", f"MLflow tracking URI {DEAD}", NO_MLFLOW),
        case("missing path", "train --config tiny_cpu --data {data} --workdir {file}", "--workdir {file}"),
    ],
    "pretrain": [
        case("missing path", "pretrain --out {file}/w.pth", "--out {file}/w.pth: {file} is not a folder"),
        case("wrong value", "pretrain --out {tmp}/w.pth --frames few", "argument --frames: invalid int value"),
        case("wrong value", "pretrain --out {user}/thesis.tex",
             "--out {user}/thesis.tex: {user}/thesis.tex is not an earlier output of `talon pretrain`"),
        case("wrong service", "pretrain --out {tmp}/w.pth", f"MLflow tracking URI {DEAD}", NO_MLFLOW),
    ],
    "sweep": [
        case("missing path", f"sweep --space {NOWHERE}.yaml --workdir {{tmp}}/w", NOWHERE),
        case("wrong value", "sweep --space {bad_yaml} --workdir {tmp}/w", "{bad_yaml}"),
        case("wrong service", "sweep --smoke-test --workdir {tmp}/w --storage s3://no-such-bucket-talon/x",
             "--storage s3://no-such-bucket-talon/x: cannot reach this storage", NO_S3),
        case("wrong service", "sweep --smoke-test --workdir {tmp}/w", f"MLflow tracking URI {DEAD}", NO_MLFLOW),
        case("wrong value", "sweep --smoke-test --workdir {user_work}", "holds thesis.tex"),
    ],
    "report": [
        case("missing path", "report --sweep nope --workdir {tmp}/w", "--sweep 'nope': no sweep run of that name"),
        case("wrong value", "report --sweep smoke --workdir {tmp}/w --mode middle",
             "argument --mode: invalid choice: 'middle'"),
        case("wrong service", "report --sweep smoke --workdir {tmp}/w", f"MLflow tracking URI {DEAD}", NO_MLFLOW),
        case("wrong value", "report --sweep smoke --workdir {user_work}", "holds thesis.tex"),
    ],
    "evaluate": [
        case("missing path", f"evaluate --model {NOWHERE} --data {{data}} --workdir {{tmp}}/w", NOWHERE),
        case("missing path", f"evaluate --model {{model}} --data {NOWHERE} --workdir {{tmp}}/w --no-mlflow", NOWHERE),
        case("wrong value", "evaluate --model {model} --data {data} --workdir {tmp}/w --actors -1",
             "--actors: expected 0 or more, got -1"),
        case("wrong value", "evaluate --model {model} --data {data} --workdir {tmp}/w --backend onnx",
             "run `talon export` first"),
        case("wrong value", "evaluate --model models:/talon@champion --data {data} --workdir {registry} --backend onnx",
             "this model has no ONNX export; run `talon export` first"),
        case("wrong service", "evaluate --model {model} --data {data} --workdir {tmp}/w", f"MLflow tracking URI {DEAD}",
             NO_MLFLOW),
        case("wrong value", "evaluate --model {model} --data {data} --split val --workdir {tmp}/w --out {user}",
             "--out {user}: holds thesis.tex"),
    ],
    "export": [
        case("missing path", f"export --model {NOWHERE} --data {{data}} --out {{tmp}}/e --workdir {{tmp}}/w", NOWHERE),
        case("wrong value", "export --model {model} --data {data} --out {tmp}/e --workdir {tmp}/w --sequences 0",
             "--sequences: expected 1 or more, got 0"),
        case("wrong service", "export --model {model} --data {data} --out {tmp}/e", f"MLflow tracking URI {DEAD}",
             NO_MLFLOW),
        case("wrong value", "export --model {model} --data {data} --out {user} --workdir {tmp}/w",
             "--out {user}: holds thesis.tex"),
    ],
    "serve": [
        case("missing path", f"serve --model {NOWHERE} --port {{port}}", NOWHERE),
        case("wrong value", "serve --model {model} --port 70000", "argument --port: expected a port number 1-65535"),
        case("wrong value", "serve --model {model} --port {port} --max-frames 0", "max_frames"),
        case("wrong service", "serve --model {model} --port {busy_port}", "--host/--port 127.0.0.1:{busy_port}: cannot "
             "listen there"),
        case("wrong service", "serve --model {model} --port {port} --tracking-uri " + DEAD,
             f"MLflow tracking URI {DEAD}: nothing answers there"),
    ],
    "stream": [
        case("missing path", f"stream --url http://127.0.0.1:{{port}} --frames {NOWHERE} --camera {{camera}}",
             f"--frames {NOWHERE}: not a folder"),
        case("missing path", f"stream --url http://127.0.0.1:{{port}} --frames {{frames}} --camera {NOWHERE}",
             f"--camera {NOWHERE}"),
        case("wrong value", "stream --url http://127.0.0.1:{port} --frames {frames} --camera {camera_no_k}",
             "--camera {camera_no_k}: missing K"),
        case("wrong value", "stream --url http://127.0.0.1:{port} --frames {frames} --camera {camera} --fps -1",
             "--fps: expected 0 or more"),
        case("wrong value", "stream --url ftp://x --frames {frames} --camera {camera}", "--url 'ftp://x'"),
        case("wrong service", f"stream --url {DEAD} --frames {{frames}} --camera {{camera}}",
             f"--url {DEAD}: no pose service stream answers"),
    ],
    "demo": [
        case("missing path", "demo --workdir {file}", "--workdir {file}: exists and is not a folder"),
        case("wrong value", "demo --smoke-test=yes --workdir {tmp}/w",
             "argument --smoke-test: ignored explicit argument"),
        case("wrong service", "demo --smoke-test --workdir {tmp}/w", f"MLflow tracking URI {DEAD}", NO_MLFLOW),
    ],
}
TABLE = [pytest.param(verb, c, id=f"{verb}-{i}-{c.kind.replace(' ', '-')}")
         for verb, cases in CASES.items() for i, c in enumerate(cases)]


@dataclass(frozen=True)
class Places:
    """The paths and ports the cases name."""

    tmp: Path
    data: Path  # a real dataset (tiny_dataset)
    model: Path  # a real checkpoint of its keypoints, with no ONNX export
    registry: Path  # a work folder whose MLflow store has models:/talon@champion, never exported
    file: Path  # a plain file
    user: Path  # a folder holding the user's thesis.tex
    user_work: Path  # a work folder whose reports/smoke holds the user's thesis.tex
    bad_yaml: Path
    mesh: Path  # a well-formed OBJ (a tetrahedron)
    frames: Path
    camera: Path
    camera_no_k: Path
    port: int  # free
    busy_port: int  # something listens there


def user_folder(folder: Path) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "thesis.tex").write_text("\\documentclass{article} % months of work\n")
    return folder


def kept(folder: Path) -> bool:
    return (folder / "thesis.tex").read_text().startswith("\\documentclass")


@pytest.fixture(scope="module")
def registry(sharp_checkpoint, tmp_path_factory) -> Path:
    """A work folder whose SQLite store registers `sharp_checkpoint` as models:/talon@champion (no export)."""
    from talon.tracking.runs import Store, ensure_experiment, ensure_run, log_artifact, register_model

    work = tmp_path_factory.mktemp("registry")
    store = Store(tracking_uri=f"sqlite:///{work / 'mlflow.db'}", artifact_root=(work / "mlartifacts").as_uri())
    run_id = ensure_run(store, ensure_experiment(store, "talon"), "never-exported")
    log_artifact(store, run_id, sharp_checkpoint, "checkpoint")
    register_model(store, run_id, "checkpoint", "talon", "champion")
    return work


@pytest.fixture(scope="module")
def busy_port() -> Iterator[int]:
    with socket.create_server(("127.0.0.1", 0)) as server:
        yield server.getsockname()[1]


@pytest.fixture
def places(tmp_path, tiny_dataset, sharp_checkpoint, registry, busy_port) -> Places:
    from talon.cluster.head import free_port

    (tmp_path / "plain.txt").write_text("a file, not a folder\n")
    (tmp_path / "tetra.obj").write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nv 0 0 1\nf 1 2 3\nf 1 2 4\nf 1 3 4\nf 2 3 4\n")
    (tmp_path / "space.yaml").write_text("name: [unclosed\n")
    frames = tmp_path / "frames"
    frames.mkdir()
    (frames / "000.png").write_bytes(next((tiny_dataset / "train").rglob("*.jpg")).read_bytes())
    (tmp_path / "camera.json").write_text(json.dumps({"K": [[300, 0, 160], [0, 300, 90], [0, 0, 1]], "width": 320,
                                                      "height": 180}))
    (tmp_path / "no-k.json").write_text(json.dumps({"width": 320, "height": 180}))
    return Places(tmp=tmp_path, data=tiny_dataset, model=sharp_checkpoint, registry=registry,
                  file=tmp_path / "plain.txt", user=user_folder(tmp_path / "mine"),
                  user_work=user_folder(tmp_path / "work" / "reports" / "smoke").parents[1],
                  bad_yaml=tmp_path / "space.yaml", mesh=tmp_path / "tetra.obj", frames=frames,
                  camera=tmp_path / "camera.json", camera_no_k=tmp_path / "no-k.json", port=free_port(),
                  busy_port=busy_port)


def run_in_process(argv: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str]:
    """`talon argv` in this process: its exit status (argparse's `SystemExit` too) and stderr."""
    capsys.readouterr()
    try:
        status = talon_main(argv)
    except SystemExit as stop:
        status = stop.code
    return status, capsys.readouterr().err


@pytest.mark.parametrize(("verb", "bad"), TABLE)
def test_bad_input_is_one_line_naming_it_with_status_2(verb, bad, places, monkeypatch, capsys):
    fields = vars(places)
    monkeypatch.delenv("MLFLOW_TRACKING_URI", raising=False)
    monkeypatch.delenv("RAY_ADDRESS", raising=False)
    for key, value in bad.env:
        if value is None:
            monkeypatch.delenv(key, raising=False)
        else:
            monkeypatch.setenv(key, value)
    status, err = run_in_process([a.format(**fields) for a in bad.argv], capsys)
    lines = err.strip().splitlines()
    assert status == 2, err[-3000:]
    assert "Traceback" not in err, err[-3000:]
    assert lines and lines[-1].startswith(f"talon {verb}: error: "), err[-3000:]
    assert bad.fragment.format(**fields) in lines[-1], lines[-1]
    assert kept(places.user) and kept(places.user_work / "reports" / "smoke")


def test_the_table_covers_every_verb_three_ways():
    from talon.cli.main import build_parser

    verbs = set(next(a for a in build_parser()._actions if a.dest == "command").choices)
    assert set(CASES) == verbs
    for verb, cases in CASES.items():
        assert len(cases) >= 3, verb
        assert {"missing path", "wrong value"} <= {c.kind for c in cases}, verb


def earlier_synth(out: Path) -> list[str]:
    return ["synth", "--out", str(out), "--sequences", "1", "--frames", "2", "--width", "160", "--height", "120",
            "--workers", "1", "--quiet"]


def test_synth_keeps_a_users_file_with_and_without_overwrite(tmp_path, capsys):
    mine = user_folder(tmp_path / "mine")
    for extra in ([], ["--overwrite"]):
        status, err = run_in_process([*earlier_synth(mine), *extra], capsys)
        assert status == 2 and kept(mine) and sorted(p.name for p in mine.iterdir()) == ["thesis.tex"], err
    assert "pass --overwrite" in err or "holds thesis.tex and is not an earlier output of `talon synth`" in err

    data = tmp_path / "data"
    assert run_in_process(earlier_synth(data), capsys)[0] == 0
    assert json.loads((data / LEDGER).read_text())["command"] == "talon synth"
    assert run_in_process([*earlier_synth(data), "--seed", "5", "--overwrite"], capsys)[0] == 0  # its own: replaced
    assert json.loads((data / "dataset_card.json").read_text())["config"]["seed"] == 5
    user_folder(data / "train")  # the user's file inside an earlier dataset
    status, err = run_in_process([*earlier_synth(data), "--overwrite"], capsys)
    assert status == 2 and kept(data / "train"), err
    assert err.strip().endswith(f"--out {data}: holds train/thesis.tex, which `talon synth` did not write; refusing "
                                "to replace it (move it away or choose another --out)")
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]  # no temporary folder left behind


def test_every_writing_verb_keeps_a_users_file(places, capsys, monkeypatch):
    """shard, evaluate, export and report (and sweep's report folder) with --out holding thesis.tex (table rows
    above), and pretrain's file output: over the user's file, and beside the user's own `<out>.json`."""
    monkeypatch.delenv("MLFLOW_TRACKING_URI", raising=False)
    mine = places.user / "weights.pth"
    mine.write_bytes(b"the user's own weights")
    status, err = run_in_process(["pretrain", "--out", str(mine)], capsys)
    assert status == 2 and "is not an earlier output of `talon pretrain`" in err, err
    assert mine.read_bytes() == b"the user's own weights"
    (places.user / "fresh.json").write_text('{"notes": "mine"}')
    status, err = run_in_process(["pretrain", "--out", str(places.user / "fresh.pth")], capsys)
    assert status == 2 and f"{places.user / 'fresh.json'} is not an earlier output" in err, err
    assert not (places.user / "fresh.pth").exists() and "mine" in (places.user / "fresh.json").read_text()
    for argv in (["shard", "--data", str(places.data), "--format", "spades", "--split", "val"],
                 ["evaluate", "--model", str(places.model), "--data", str(places.data), "--split", "val",
                  "--workdir", str(places.tmp / "w"), "--no-mlflow"],
                 ["export", "--model", str(places.model), "--data", str(places.data), "--workdir",
                  str(places.tmp / "w"), "--no-mlflow"]):
        status, err = run_in_process([*argv, "--out", str(places.user)], capsys)
        assert status == 2 and f"--out {places.user}: holds fresh.json and is not an earlier output" in err, err
        assert kept(places.user) and sorted(p.name for p in places.user.iterdir()) == [
            "fresh.json", "thesis.tex", "weights.pth"]


def test_storage_on_a_reachable_store_needs_its_bucket(s3, tmp_path):
    """On the session's S3 server (moto): a bucket that is there is taken, one that is not is refused up front."""
    from talon.cli.errors import InputError
    from talon.storage.location import storage_uri

    assert storage_uri(s3.uri("runs"), tmp_path) == s3.uri("runs")
    with pytest.raises(InputError, match="--storage s3://no-such-bucket-talon/x: no bucket 'no-such-bucket-talon'"):
        storage_uri("s3://no-such-bucket-talon/x", tmp_path)


def test_the_console_script_prints_one_line(tmp_path):
    """The real process: `talon synth` on a user's folder, and `talon train` against a Ray address where nothing
    listens (refused at once, not after Ray's minutes of retries)."""
    mine = user_folder(tmp_path / "mine")
    done = subprocess.run([TALON, "synth", "--out", str(mine)], capture_output=True, text=True, timeout=120)
    assert done.returncode == 2 and kept(mine)
    assert done.stderr == (f"talon synth: error: --out {mine}: exists and is not empty; pass --overwrite to replace "
                           "an earlier output of `talon synth`\n")
    (tmp_path / "data").mkdir()
    env = {k: v for k, v in os.environ.items() if k != "MLFLOW_TRACKING_URI"}
    start = time.monotonic()
    done = subprocess.run([TALON, "train", "--data", str(tmp_path / "data"), "--workdir", str(tmp_path / "w")],
                          capture_output=True, text=True, timeout=120, env={**env, "RAY_ADDRESS": "127.0.0.1:9"})
    assert done.returncode == 2 and "Traceback" not in done.stderr, done.stderr[-3000:]
    assert done.stderr.strip().splitlines()[-1].startswith("talon train: error: RAY_ADDRESS 127.0.0.1:9: nothing "
                                                           "answers there")
    assert time.monotonic() - start < 60


def test_a_ray_job_with_bad_input_fails_with_the_same_line(ray_head, capfd):
    """`ray job submit` of an entry script given a missing dataset: status FAILED, and the job's logs end with
    the one line the command prints, no traceback."""
    from ray.job_submission import JobStatus, JobSubmissionClient

    from talon.cluster.head import submit

    status = submit(ray_head.dashboard, REPO, ["python", "ray_jobs/train.py", "--data", NOWHERE])
    out = capfd.readouterr().out
    assert status != 0, out[-3000:]
    job_id = re.search(r"raysubmit_\w+", out).group(0)
    client = JobSubmissionClient(ray_head.dashboard)
    assert client.get_job_status(job_id) == JobStatus.FAILED
    logs = client.get_job_logs(job_id)
    assert "Traceback" not in logs, logs[-3000:]
    assert logs.strip().splitlines()[-1] == f"ray_jobs/train.py: error: --data {NOWHERE}: no such dataset folder"
