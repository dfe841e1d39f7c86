"""A local Ray head started and stopped by a command (the main job): `ray start --head` with its dashboard on
loopback, so work reaches it through `ray job submit` exactly as it would reach a cluster."""

from __future__ import annotations

import os
import socket
import subprocess
import sys
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

BIN = Path(sys.executable).parent
HEAD_CPUS = 6  # logical: Train workers, Ray Data and Tune trials each claim CPUs (see session.py)


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def ray_env() -> dict[str, str]:
    """This environment with its interpreter first on PATH, so job entrypoints (`python ...`) use it."""
    return {**os.environ, "RAY_USAGE_STATS_ENABLED": "0", "PATH": f"{BIN}{os.pathsep}{os.environ.get('PATH', '')}"}


@contextmanager
def local_head(num_cpus: int = HEAD_CPUS) -> Iterator[str]:
    """Start a head on loopback, yield its dashboard address for `ray job submit`, stop it afterwards."""
    env = ray_env()
    subprocess.run([str(BIN / "ray"), "get-auth-token", "--generate"], check=True, env=env, capture_output=True)
    dash = free_port()
    subprocess.run([str(BIN / "ray"), "start", "--head", "--node-ip-address=127.0.0.1", f"--port={free_port()}",
                    f"--num-cpus={num_cpus}", "--include-dashboard=true", "--dashboard-host=127.0.0.1",
                    f"--dashboard-port={dash}", "--disable-usage-stats"], check=True, env=env)
    try:
        yield f"http://127.0.0.1:{dash}"
    finally:
        subprocess.run([str(BIN / "ray"), "stop"], env=env, capture_output=True)


def submit(address: str, working_dir: Path, entrypoint: list[str]) -> int:
    """`ray job submit` and wait, streaming the job's output; returns the job's exit status."""
    cmd = [str(BIN / "ray"), "job", "submit", "--address", address, "--working-dir", str(working_dir), "--",
           *entrypoint]
    return subprocess.run(cmd, env=ray_env(), cwd=working_dir).returncode
