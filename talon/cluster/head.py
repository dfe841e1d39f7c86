"""A local Ray head started and stopped by a command (the main job): `ray start --head` with its dashboard on
loopback, so work reaches it through Ray's job submission exactly as it would reach a cluster."""

from __future__ import annotations

import asyncio
import contextlib
import os
import shlex
import signal
import socket
import subprocess
import sys
import tempfile
import urllib.error
import urllib.request
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

from tenacity import (
    retry,
    retry_if_exception,
    retry_if_exception_type,
    stop_after_attempt,
    stop_after_delay,
    wait_fixed,
)

BIN = Path(sys.executable).parent
# Logical CPUs for a local Ray (this head, or the in-process one of `talon.cluster.session`) on a small machine:
# Train workers, Ray Data tasks and a Tune trial each claim CPUs, and with only the physical count (2 here) Data
# gets none and the stream stalls.
LOCAL_CPUS = 6
# Ray Train on a Ray that runs on this one machine (this head, or `talon.cluster.session`'s): nothing drains a
# local node, so no preemption watcher (an actor, one more process to start for every run), and the
# controller polls its workers every 0.5 s, not every 2 s (Ray's default, sized for clusters), which each run
# waits for once to start and once to end.
LOCAL_TRAIN_ENV = {"RAY_TRAIN_ENABLE_PREEMPTION_WATCHER": "0", "RAY_TRAIN_HEALTH_CHECK_INTERVAL_S": "0.5"}


def free_ports(n: int) -> list[int]:
    """`n` distinct free loopback ports: every socket stays bound until all are chosen, so the OS cannot hand
    the same port out twice (it did: a head's GCS and dashboard once got one port and the head refused to
    start)."""
    with contextlib.ExitStack() as stack:
        sockets = [stack.enter_context(socket.socket()) for _ in range(n)]
        for s in sockets:
            s.bind(("127.0.0.1", 0))
        return [s.getsockname()[1] for s in sockets]


def free_port() -> int:
    return free_ports(1)[0]


def local_train_env() -> dict[str, str]:
    """`LOCAL_TRAIN_ENV`, with the values this environment sets kept."""
    return {k: os.environ.get(k, v) for k, v in LOCAL_TRAIN_ENV.items()}


def ray_env() -> dict[str, str]:
    """This environment with its interpreter first on PATH, so job entrypoints (`python ...`) use it."""
    return {**os.environ, "RAY_USAGE_STATS_ENABLED": "0", "PATH": f"{BIN}{os.pathsep}{os.environ.get('PATH', '')}"}


def wait_for_jobs_api(address: str, head: subprocess.Popen, log: str, timeout: float = 120.0) -> None:
    """Block until the dashboard answers (any HTTP status: it needs a token), asking every 0.5 s; raises
    `RuntimeError` when the head process died, `TimeoutError` when nothing answered within `timeout` s."""

    @retry(retry=retry_if_exception_type(OSError), stop=stop_after_delay(timeout), wait=wait_fixed(0.5),
           reraise=True)
    def ask() -> None:
        if head.poll() is not None:
            raise RuntimeError(f"ray start --head exited with status {head.returncode}; its output is in {log}")
        try:
            urllib.request.urlopen(f"{address}/api/version", timeout=2).close()
        except urllib.error.HTTPError:
            return  # an answer, if a refusal

    try:
        ask()
    except OSError as err:
        raise TimeoutError(f"the local Ray head's dashboard at {address} did not answer within {timeout:.0f} s"
                           ) from err


@dataclass(frozen=True)
class Head:
    address: str  # GCS address, for `ray.init(address=...)`
    dashboard: str  # http address, for `ray job submit --address`
    log: Path  # the head's own output, kept after it stops


@contextmanager
def local_head(num_cpus: int = LOCAL_CPUS, temp_dir: Path | None = None) -> Iterator[Head]:
    """Start a head on loopback, yield its addresses, stop it (and only it) afterwards."""
    # Stopped only once its work is done, the head has nothing to drain: no wait of up to 30 s on SIGTERM for
    # Serve proxies to quiesce (Ray's default, meant for nodes under Kubernetes).
    env = {**ray_env(), **local_train_env(), "RAY_GRACEFUL_SHUTDOWN_DRAIN_TIMEOUT_S": "0"}
    # Ray 2.59+ enables token auth: make sure ~/.ray/auth_token exists (created once, never printed).
    subprocess.run([str(BIN / "ray"), "get-auth-token", "--generate"], check=True, env=env, capture_output=True)
    # The node's agents and its Ray Client server default to fixed ports (52365, 10001, ...); a second head on
    # the machine (a test session's, a user's own) would leave this one without a job agent ("No available agent
    # to submit job"). Free ports.
    flags = ("dashboard-agent-listen-port", "dashboard-agent-grpc-port", "metrics-export-port",
             "runtime-env-agent-port", "ray-client-server-port")
    port, dash, *agent_ports = free_ports(2 + len(flags))
    agents = [f"--{flag}={p}" for flag, p in zip(flags, agent_ports, strict=True)]
    address = f"http://127.0.0.1:{dash}"
    # The head's own output (and its shutdown noise on SIGTERM) goes to a log, named if it fails to start.
    log = tempfile.NamedTemporaryFile(prefix="talon-ray-head-", suffix=".log", delete=False)
    # `--block` keeps the head's processes under this one, so stopping it stops this head only (`ray stop`
    # would stop every Ray on the machine).
    head = subprocess.Popen([str(BIN / "ray"), "start", "--head", "--block", "--node-ip-address=127.0.0.1",
                             f"--port={port}", f"--num-cpus={num_cpus}", "--num-gpus=0", "--include-dashboard=true",
                             "--dashboard-host=127.0.0.1", f"--dashboard-port={dash}", "--disable-usage-stats", *agents,
                             *([f"--temp-dir={temp_dir}"] if temp_dir else [])],
                            env=env, start_new_session=True, stdout=log, stderr=subprocess.STDOUT)
    try:
        wait_for_jobs_api(address, head, log.name)
        yield Head(address=f"127.0.0.1:{port}", dashboard=address, log=Path(log.name))
    finally:
        # SIGTERM to `ray start` alone: its handler stops the node's processes in order, where a signal to the
        # whole group races them (docs/results.md, "Measurements behind defaults"). Whatever it leaves in the
        # group is killed after it.
        head.send_signal(signal.SIGTERM)  # nothing when a head that failed to start is gone already
        with contextlib.suppress(subprocess.TimeoutExpired):
            head.wait(timeout=60)
        with contextlib.suppress(ProcessLookupError):  # the group is empty
            os.killpg(head.pid, signal.SIGKILL)
        log.close()


# A fresh head's dashboard answers before its node's job agent has registered; a submission in that window is
# refused with this message before any job exists, so it is safe to submit again.
NO_AGENT = "No available agent to submit job"


def submit(address: str, working_dir: Path, entrypoint: list[str], attempts: int = 12, wait_s: float = 5.0) -> int:
    """Submit `entrypoint` as a Ray job to the head whose dashboard is `address`, with `working_dir` shipped as
    the job's working directory (Ray's `JobSubmissionClient`, what `ray job submit` runs), print its id and
    stream its output until it ends; returns the driver's exit status (1 for a job that ended without one:
    stopped, or failed before its driver ran). A submission the head refuses for want of a job agent
    (`NO_AGENT`) is sent again every `wait_s` seconds, `attempts` times in all."""
    from ray.job_submission import JobStatus, JobSubmissionClient  # Ray loads here, not for `talon --help`

    client = JobSubmissionClient(address)

    @retry(retry=retry_if_exception(lambda err: NO_AGENT in str(err)), stop=stop_after_attempt(attempts),
           wait=wait_fixed(wait_s), reraise=True,
           before_sleep=lambda _: print(f"the head has no job agent yet; submitting again in {wait_s:.0f} s",
                                        flush=True))
    def send() -> str:
        return client.submit_job(entrypoint=shlex.join(entrypoint), runtime_env={"working_dir": str(working_dir)})

    job_id = send()
    print(f"submitted job {job_id} to {address}", flush=True)

    async def stream() -> None:
        async for lines in client.tail_job_logs(job_id):
            print(lines, end="", flush=True)

    asyncio.run(stream())
    info = client.get_job_info(job_id)
    print(f"job {job_id}: {info.status}", flush=True)
    if info.driver_exit_code is not None:
        return info.driver_exit_code
    return 0 if info.status == JobStatus.SUCCEEDED else 1
