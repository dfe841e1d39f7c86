"""Cluster storage services on loopback, started once for this folder: PostgreSQL (Debian's `postgresql`
package) and an MLflow tracking server whose backend store is that database and whose artifacts go to the
session's S3 bucket (moto). The server can be stopped and started again on the same port and database, as a
tracking outage does to a running job."""

from __future__ import annotations

import glob
import os
import pwd
import shutil
import signal
import subprocess
import tempfile
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import pytest
from services import S3Server, start_mlflow, stop

from talon.cluster.head import free_port

PG_USER = "talon"


def _pg_tool(name: str) -> str:
    found = shutil.which(name) or next(iter(sorted(glob.glob(f"/usr/lib/postgresql/*/bin/{name}"))), None)
    if found is None:
        pytest.fail(f"the cluster-storage tests need PostgreSQL's {name}: apt-get install postgresql "
                    "(make test installs it)")
    return found


@dataclass(frozen=True)
class Postgres:
    port: int

    def uri(self, database: str) -> str:
        return f"postgresql://{PG_USER}@127.0.0.1:{self.port}/{database}"


@pytest.fixture(scope="package")
def postgres() -> Iterator[Postgres]:
    """A throwaway PostgreSQL cluster with trust auth on 127.0.0.1. Run as the `postgres` user when the tests
    run as root (the server refuses root), in a folder of its own outside pytest's private temp folder."""
    import psycopg

    root = Path(tempfile.mkdtemp(prefix="talon-pg-"))
    as_user: list[str] = []
    if os.geteuid() == 0:
        owner = pwd.getpwnam("postgres")
        os.chown(root, owner.pw_uid, owner.pw_gid)
        as_user = ["runuser", "-u", "postgres", "--"]
    data, port = root / "data", free_port()
    subprocess.run([*as_user, _pg_tool("initdb"), "-D", str(data), "-A", "trust", "-U", PG_USER, "--no-sync"],
                   check=True, capture_output=True)
    proc = subprocess.Popen([*as_user, _pg_tool("postgres"), "-D", str(data), "-h", "127.0.0.1", "-p", str(port),
                             "-k", str(root), "-F"], stdout=open(os.devnull, "wb"), stderr=subprocess.STDOUT)
    try:
        deadline = time.monotonic() + 60
        while True:
            try:
                conn = psycopg.connect(host="127.0.0.1", port=port, user=PG_USER, dbname="postgres", autocommit=True)
                break
            except psycopg.OperationalError:
                if time.monotonic() > deadline or proc.poll() is not None:
                    raise
                time.sleep(0.3)
        conn.execute("CREATE DATABASE mlflow")
        conn.close()
        yield Postgres(port=port)
    finally:
        proc.send_signal(signal.SIGINT)  # "fast" shutdown: SIGTERM's "smart" one waits for every session to end
        stop(proc)
        shutil.rmtree(root, ignore_errors=True)


@dataclass
class Tracking:
    """`mlflow server` on PostgreSQL with S3 artifacts, restartable on the same port."""

    backend: str
    artifacts: str
    port: int
    log: Path
    proc: subprocess.Popen | None = field(default=None, repr=False)

    @property
    def uri(self) -> str:
        return f"http://127.0.0.1:{self.port}"

    def start(self) -> None:
        self.proc = start_mlflow(self.backend, self.artifacts, self.port, self.log)

    def stop(self) -> None:
        if self.proc is not None:
            stop(self.proc, timeout=10.0)
            self.proc = None


@pytest.fixture(scope="package")
def tracking(postgres: Postgres, s3: S3Server, tmp_path_factory) -> Iterator[Tracking]:
    server = Tracking(backend=postgres.uri("mlflow"), artifacts=s3.uri("mlflow"), port=free_port(),
                      log=tmp_path_factory.mktemp("tracking") / "server.log")
    server.start()
    try:
        yield server
    finally:
        server.stop()
