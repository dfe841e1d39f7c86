"""Shared fixtures. Tests use tiny random models and generated data; nothing is downloaded.

Integration fixtures start the real components on loopback, once per session: a Ray head (`ray start --head`,
with its dashboard so `ray job submit` works) that in-process code joins with `ray.init(address=...)`, and an
MLflow tracking server.
"""

from __future__ import annotations

import os
import shutil
import socket
import subprocess
import sys
import time
import urllib.error
import urllib.request
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

# Two cores: keep torch and BLAS from oversubscribing when pytest and Ray workers share them.
os.environ.setdefault("OMP_NUM_THREADS", "1")
BIN = Path(sys.executable).parent
RAY_CPUS = 6  # logical CPUs: Train workers, Ray Data and Tune trials all claim some (see talon/train/session.py)


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(0)


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_http(url: str, timeout: float = 90.0) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        try:
            with urllib.request.urlopen(url, timeout=2):
                return
        except urllib.error.HTTPError:
            return  # it answered (e.g. 401 without a token): it is up
        except OSError:
            time.sleep(0.5)
    raise TimeoutError(f"{url} did not answer within {timeout} s")


@dataclass(frozen=True)
class RayHead:
    address: str  # GCS address for ray.init
    dashboard: str  # http address for `ray job submit`


@pytest.fixture(scope="session")
def ray_head(tmp_path_factory) -> Iterator[RayHead]:
    """A local Ray head for the whole session; in-process code is connected to it."""
    import ray

    port, dash = free_port(), free_port()
    temp = tmp_path_factory.mktemp("ray")
    # The head's processes (and `ray job submit` entrypoints) must find this environment's python first.
    env = {**os.environ, "RAY_USAGE_STATS_ENABLED": "0", "PATH": f"{BIN}{os.pathsep}{os.environ.get('PATH', '')}"}
    # Ray 2.59+ enables token auth: make sure ~/.ray/auth_token exists (created once, never printed).
    subprocess.run([str(BIN / "ray"), "get-auth-token", "--generate"], check=True, env=env, capture_output=True,
                   timeout=60)
    subprocess.run([str(BIN / "ray"), "start", "--head", "--node-ip-address=127.0.0.1", f"--port={port}",
                    f"--num-cpus={RAY_CPUS}", "--num-gpus=0", "--include-dashboard=true",
                    "--dashboard-host=127.0.0.1", f"--dashboard-port={dash}", f"--temp-dir={temp}",
                    "--disable-usage-stats"], check=True, env=env, capture_output=True, timeout=180)
    head = RayHead(address=f"127.0.0.1:{port}", dashboard=f"http://127.0.0.1:{dash}")
    try:
        wait_http(f"{head.dashboard}/api/version")
        ray.init(address=head.address, log_to_driver=True)
        yield head
    finally:
        ray.shutdown()
        subprocess.run([str(BIN / "ray"), "stop", "--force"], capture_output=True, timeout=120)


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
        wait_http(f"http://127.0.0.1:{port}/health", timeout=120)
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


def which(name: str) -> str:
    path = shutil.which(name, path=str(BIN)) or shutil.which(name)
    if path is None:
        raise FileNotFoundError(name)
    return path
