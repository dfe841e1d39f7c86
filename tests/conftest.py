"""Shared fixtures. Tests use tiny random models and generated data; nothing is downloaded.

Integration fixtures start the real components on loopback, once per session: a Ray head (`ray start --head`,
with its dashboard so `ray job submit` works) that in-process code joins with `ray.init(address=...)`, and an
MLflow tracking server.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import time
import urllib.request
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from talon.train.head import Head, free_port, local_head

# Two cores: keep torch and BLAS from oversubscribing when pytest and Ray workers share them.
os.environ.setdefault("OMP_NUM_THREADS", "1")
BIN = Path(sys.executable).parent


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(0)


@pytest.fixture(scope="session")
def ray_head(tmp_path_factory) -> Iterator[Head]:
    """A local Ray head for the whole session (`ray start --head`, dashboard for `ray job submit`); in-process
    code is connected to it."""
    import ray

    with local_head(temp_dir=tmp_path_factory.mktemp("ray")) as head:
        ray.init(address=head.address, log_to_driver=True)
        try:
            yield head
        finally:
            ray.shutdown()


@dataclass(frozen=True)
class MlflowServer:
    uri: str
    root: Path


@pytest.fixture(scope="session")
def mlflow_server(tmp_path_factory) -> Iterator[MlflowServer]:
    """`mlflow server` on loopback with an SQLite store and served artifacts."""
    root = tmp_path_factory.mktemp("mlflow")
    port = free_port()
    proc = subprocess.Popen(
        [str(BIN / "mlflow"), "server", "--host", "127.0.0.1", "--port", str(port), "--workers", "1",
         "--backend-store-uri", f"sqlite:///{root / 'mlflow.db'}", "--artifacts-destination", str(root / "artifacts"),
         "--allowed-hosts", f"127.0.0.1:{port},localhost:{port}"],
        stdout=open(root / "server.log", "wb"), stderr=subprocess.STDOUT)
    try:
        wait_http(f"http://127.0.0.1:{port}/health", timeout=300.0)  # its imports took 100 s on a busy 2-core CPU
        yield MlflowServer(uri=f"http://127.0.0.1:{port}", root=root)
    finally:
        proc.terminate()
        try:
            proc.wait(timeout=30)
        except subprocess.TimeoutExpired:
            proc.kill()


@pytest.fixture(scope="session")
def tiny_dataset(tmp_path_factory) -> Path:
    """A small synthetic SPADES dataset (5 sequences x 24 frames at 320 x 180) shared by training tests."""
    from talon.data.synthetic import SynthConfig, generate

    root = tmp_path_factory.mktemp("tiny-data") / "spades"
    generate(root, SynthConfig(format="spades", sequences=5, frames=24, width=320, height=180, seed=3))
    return root


SHARPEN = 100.0  # scales a random heatmap head so its keypoints depend on the image and PnP succeeds


@pytest.fixture(scope="session")
def sharp_checkpoint(tiny_dataset, tmp_path_factory) -> Path:
    """An untrained tiny model (the CPU preset) whose random keypoints are image-dependent, so comparisons of
    two paths over it are not trivial."""
    import torch

    from talon.config import load_config
    from talon.data.formats.base import KeypointModel
    from talon.model_source import random_init_checkpoint

    keypoints = KeypointModel.from_json(tiny_dataset / "keypoints.json")
    folder = random_init_checkpoint(tmp_path_factory.mktemp("sharp") / "checkpoint", load_config("tiny_cpu"),
                                    keypoints)
    state = torch.load(folder / "model.pt", weights_only=True)
    state["decoder.head.weight"] = state["decoder.head.weight"] * SHARPEN
    torch.save(state, folder / "model.pt")
    return folder


def wait_http(url: str, timeout: float = 120.0) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        try:
            with urllib.request.urlopen(url, timeout=2):
                return
        except OSError:
            time.sleep(0.5)
    raise TimeoutError(f"{url} did not answer within {timeout} s")


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    """GPU tests run only where CUDA is present (the lent device machine)."""
    try:
        import torch

        has_gpu = torch.cuda.is_available()
    except ImportError:
        has_gpu = False
    skip = pytest.mark.skip(reason="needs a CUDA GPU")
    for item in items:
        if "gpu" in item.keywords and not has_gpu:
            item.add_marker(skip)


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

