"""Starting and stopping the real servers the fixtures use, on loopback."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
import urllib.request
from dataclasses import dataclass
from pathlib import Path

BIN = Path(sys.executable).parent


@dataclass(frozen=True)
class S3Server:
    endpoint: str
    bucket: str

    def uri(self, *parts: str) -> str:
        return "s3://" + "/".join([self.bucket, *parts])


def start_mlflow(backend: str, artifacts: str, port: int, log: Path) -> subprocess.Popen:
    """`mlflow server` on loopback serving artifacts from `artifacts`, once it answers.

    Without MLflow 3's job execution (GenAI scorer jobs, which TALON does not use): it starts 8 Huey consumer
    processes of about 245 MB each for the server's lifetime. Measured on 2 cores beside a training run: up in
    10.6 s and down in 7.2 s with them, 7.2 s and 1.5 s without."""
    proc = subprocess.Popen(
        [str(BIN / "mlflow"), "server", "--host", "127.0.0.1", "--port", str(port), "--workers", "1",
         "--backend-store-uri", backend, "--artifacts-destination", artifacts,
         "--allowed-hosts", f"127.0.0.1:{port},localhost:{port}"],
        stdout=open(log, "ab"), stderr=subprocess.STDOUT,
        env={**os.environ, "MLFLOW_SERVER_ENABLE_JOB_EXECUTION": "false"})
    try:
        # Its imports took 100 s on a busy 2-core CPU.
        wait_http(f"http://127.0.0.1:{port}/health", timeout=300.0, proc=proc, log=log)
    except BaseException:
        stop(proc)
        raise
    return proc


def stop(proc: subprocess.Popen, timeout: float = 30.0) -> None:
    proc.terminate()
    try:
        proc.wait(timeout=timeout)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()


def run_to_end(cmd: list[str], timeout: float, grace: float = 120.0, **popen) -> subprocess.CompletedProcess:
    """`subprocess.run(cmd, capture_output=True, text=True)`, but a command still running after `timeout` s is
    stopped as a user would stop it: SIGTERM, so it can stop what it started in sessions of their own (a local Ray
    head that its SIGKILL would orphan), then SIGKILL to its process group after `grace` s. Raises TimeoutError
    with the tail of its output."""
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True,
                            **popen)
    try:
        out, err = proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        proc.terminate()
        try:
            out, err = proc.communicate(timeout=grace)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            out, err = proc.communicate()
        raise TimeoutError(f"{' '.join(cmd)} still ran after {timeout:.0f} s and was stopped (status "
                           f"{proc.returncode}):\n{out[-3000:]}{err[-3000:]}") from None
    return subprocess.CompletedProcess(cmd, proc.returncode, out, err)


def wait_http(url: str, timeout: float = 120.0, proc: subprocess.Popen | None = None, log: Path | None = None
              ) -> None:
    """Block until `url` answers; fail at once, naming `log`, if the server process `proc` exits first."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if proc is not None and proc.poll() is not None:
            raise RuntimeError(f"{url}: the server exited with status {proc.returncode}; its output is in {log}")
        try:
            with urllib.request.urlopen(url, timeout=2):
                return
        except OSError:
            time.sleep(0.5)
    raise TimeoutError(f"{url} did not answer within {timeout} s")
