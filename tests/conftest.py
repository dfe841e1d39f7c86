"""Shared fixtures. Tests use tiny random models and generated data; nothing is downloaded.

Integration fixtures start the real components on loopback, once per session: a Ray head (`ray start --head`,
with its dashboard so `ray job submit` works) that in-process code joins with `ray.init(address=...)`, an
S3-compatible object store (moto in server mode) that the standard AWS variables name for the whole session, an
MLflow tracking server, and for the cluster-storage tests PostgreSQL with an MLflow server on it.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import tempfile
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
from services import S3Server, start_mlflow, stop, wait_http

from talon.cluster.head import Head, free_port, local_head

# Two cores: keep torch and BLAS from oversubscribing when pytest and Ray workers share them.
os.environ.setdefault("OMP_NUM_THREADS", "1")
BIN = Path(sys.executable).parent


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(0)


@pytest.fixture(scope="session")
def s3(tmp_path_factory) -> Iterator[S3Server]:
    """moto's S3 server on loopback with one bucket. `AWS_ENDPOINT_URL` and the keys are set in this process's
    environment before the Ray head starts, so the head's workers inherit them as a cluster's nodes would."""
    import boto3

    port = free_port()
    log = tmp_path_factory.mktemp("s3") / "moto.log"
    proc = subprocess.Popen([str(BIN / "moto_server"), "-H", "127.0.0.1", "-p", str(port)],
                            stdout=open(log, "wb"), stderr=subprocess.STDOUT)
    endpoint = f"http://127.0.0.1:{port}"
    with pytest.MonkeyPatch.context() as mp:
        for key, value in {"AWS_ENDPOINT_URL": endpoint, "AWS_ACCESS_KEY_ID": "talon-test",
                           "AWS_SECRET_ACCESS_KEY": "talon-test", "AWS_DEFAULT_REGION": "us-east-1"}.items():
            mp.setenv(key, value)
        try:
            wait_http(f"{endpoint}/moto-api/", timeout=120.0, proc=proc, log=log)
            boto3.client("s3").create_bucket(Bucket="talon-test")
            yield S3Server(endpoint=endpoint, bucket="talon-test")
        finally:
            stop(proc)


@pytest.fixture(scope="session")
def ray_head(s3) -> Iterator[Head]:
    """A local Ray head for the whole session (`ray start --head`, dashboard for `ray job submit`); in-process
    code is connected to it. It starts after the S3 server so that its workers can reach the bucket."""
    import ray

    # A short folder of its own: the head's Unix sockets live under it, and AF_UNIX paths stop at 107 bytes
    # (pytest's per-worker folders under xdist, `.../popen-gw0/ray0/session_.../sockets/...`, pass that).
    temp = Path(tempfile.mkdtemp(prefix="talon-ray-"))
    try:
        with local_head(temp_dir=temp) as head:
            ray.init(address=head.address, log_to_driver=True)
            try:
                yield head
            finally:
                ray.shutdown()
    finally:
        shutil.rmtree(temp, ignore_errors=True)


@dataclass(frozen=True)
class MlflowServer:
    uri: str
    root: Path


@pytest.fixture(scope="session")
def mlflow_server(tmp_path_factory) -> Iterator[MlflowServer]:
    """`mlflow server` on loopback with an SQLite store and served artifacts."""
    root = tmp_path_factory.mktemp("mlflow")
    port = free_port()
    proc = start_mlflow(f"sqlite:///{root / 'mlflow.db'}", str(root / "artifacts"), port, root / "server.log")
    try:
        yield MlflowServer(uri=f"http://127.0.0.1:{port}", root=root)
    finally:
        stop(proc)


@pytest.fixture(scope="session")
def tiny_dataset(tmp_path_factory) -> Path:
    """A small synthetic SPADES dataset (5 sequences x 24 frames at 320 x 180) shared by training tests."""
    from talon.data.synthetic import SynthConfig, generate

    root = tmp_path_factory.mktemp("tiny-data") / "spades"
    generate(root, SynthConfig(format="spades", sequences=5, frames=24, width=320, height=180, seed=3))
    return root


@pytest.fixture(scope="session")
def reference_run(ray_head, mlflow_server, tiny_dataset, tmp_path_factory):
    """One uninterrupted training of the CPU preset on `tiny_dataset` (2 epochs on 2 DDP workers, lr 1e-3, local
    storage), logged to the MLflow server and registered there as `talon@champion`: the run that other ways of
    training the same job (remote storage, a resume, a killed worker) must reproduce exactly. It starts a new Ray
    Data stream at each epoch (`train.epochs_per_stream=1`, where the preset's one stream covers the whole fit):
    the clips are a pure function of (seed, epoch), so the rollover changes no weight, which the runs compared
    with it show. Shared because each fit costs Ray start-up."""
    from runs import reference_job

    from talon.train.driver import fit, start_tracking

    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("MLFLOW_TRACKING_URI", mlflow_server.uri)
        job = reference_job(tmp_path_factory.mktemp("reference"), tiny_dataset, "reference",
                            "train.epochs_per_stream=1", register_alias="champion")
        return fit(job, *start_tracking(job))


SHARPEN = 100.0  # scales a random heatmap head so its keypoints depend on the image and PnP succeeds


@pytest.fixture(scope="session")
def sharp_checkpoint(tiny_dataset, tmp_path_factory) -> Path:
    """An untrained tiny model (the CPU preset) whose random keypoints are image-dependent, so comparisons of
    two paths over it are not trivial."""
    import torch

    from talon.config.schema import load_config
    from talon.data.formats.base import KeypointModel
    from talon.inference.source import random_init_checkpoint

    keypoints = KeypointModel.from_json(tiny_dataset / "keypoints.json")
    folder = random_init_checkpoint(tmp_path_factory.mktemp("sharp") / "checkpoint", load_config("tiny_cpu"),
                                    keypoints)
    state = torch.load(folder / "model.pt", weights_only=True)
    state["decoder.head.weight"] = state["decoder.head.weight"] * SHARPEN
    torch.save(state, folder / "model.pt")
    return folder


# Package-scoped services (tests/serve/conftest.py, tests/cluster/conftest.py) and the shared reference fit
# start once per pytest-xdist worker that needs them: their tests share one worker (`--dist loadgroup`).
SHARED_GROUPS = {"serve": "serve", "cluster": "cluster"}
SHARED_FIXTURE_GROUPS = {"reference_run": "cluster"}


def xdist_group(item: pytest.Item) -> str:
    """The pytest-xdist group of a test: its package's where the package holds shared services, the reference
    fit's group where it uses that fit, else its file's."""
    tests = Path(__file__).parent
    package = Path(item.path).relative_to(tests).parts[0] if Path(item.path).is_relative_to(tests) else ""
    for fixture, group in SHARED_FIXTURE_GROUPS.items():
        if fixture in item.fixturenames:
            return group
    return SHARED_GROUPS.get(package, item.nodeid.split("::")[0])


# The longest groups, longest first (`pytest --durations=0` on 2 cores). pytest-xdist hands groups out in
# collection order under `--no-loadscope-reorder` (`make test`); its default order, by number of tests, left
# these few-test long groups to the end, where one worker ran them while the other idled.
LONGEST_GROUPS = ("tests/test_benchmarks.py", "cluster", "tests/train/test_training.py", "tests/train/test_sweep.py",
                  "serve", "tests/eval/test_eval_cli.py", "tests/test_bad_input.py", "tests/train/test_pretrain.py",
                  "tests/test_errors.py")


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    """GPU tests run only where CUDA is present (the lent device machine); every test gets its xdist group, and
    the longest groups run first (`LONGEST_GROUPS`), each in its collection order."""
    try:
        import torch

        has_gpu = torch.cuda.is_available()
    except ImportError:
        has_gpu = False
    skip = pytest.mark.skip(reason="needs a CUDA GPU")
    groups = {item.nodeid: xdist_group(item) for item in items}
    for item in items:
        if "gpu" in item.keywords and not has_gpu:
            item.add_marker(skip)
        item.add_marker(pytest.mark.xdist_group(groups[item.nodeid]))
    rank = {group: i for i, group in enumerate(LONGEST_GROUPS)}
    items.sort(key=lambda item: rank.get(groups[item.nodeid], len(LONGEST_GROUPS)))  # stable: order kept within


@pytest.fixture(scope="session")
def rendered() -> Callable[[str], str]:
    """`rendered(url)`: the page's DOM after its scripts ran, from headless Chromium (Debian's `chromium`)."""
    exe = shutil.which("chromium")
    if exe is None:
        pytest.fail("the browser tests need headless Chromium: apt-get install chromium (make test installs it)")

    def render(url: str) -> str:
        done = subprocess.run([exe, "--headless", "--no-sandbox", "--disable-gpu", "--virtual-time-budget=20000",
                               "--dump-dom", url], capture_output=True, text=True, timeout=180)
        assert done.returncode == 0, done.stderr[-2000:]
        return done.stdout

    return render

