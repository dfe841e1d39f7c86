"""The local head: its ports all distinct and bindable, so its components never collide; its workers see the local
machine's Ray Train settings; stopped, nothing of it is left."""

import os
import socket
import subprocess
import time

import pytest

from talon.cluster.head import free_ports, local_head, local_train_env


def test_free_ports_are_distinct_and_free():
    ports = free_ports(64)
    assert len(set(ports)) == 64
    for port in ports[:8]:
        with socket.socket() as s:
            s.bind(("127.0.0.1", port))  # raises if the port were taken


def test_local_train_settings_keep_what_the_environment_sets(monkeypatch):
    monkeypatch.delenv("RAY_TRAIN_ENABLE_PREEMPTION_WATCHER", raising=False)
    monkeypatch.setenv("RAY_TRAIN_HEALTH_CHECK_INTERVAL_S", "3")
    assert local_train_env() == {"RAY_TRAIN_ENABLE_PREEMPTION_WATCHER": "0", "RAY_TRAIN_HEALTH_CHECK_INTERVAL_S": "3"}


@pytest.mark.integration
def test_the_local_heads_workers_run_ray_train_without_a_preemption_watcher_and_poll_every_half_second(ray_head):
    import ray

    @ray.remote(num_cpus=0)
    def train_env() -> dict[str, str | None]:
        return {k: os.environ.get(k) for k in ("RAY_TRAIN_ENABLE_PREEMPTION_WATCHER",
                                               "RAY_TRAIN_HEALTH_CHECK_INTERVAL_S")}

    assert ray.get(train_env.remote(), timeout=120) == {"RAY_TRAIN_ENABLE_PREEMPTION_WATCHER": "0",
                                                        "RAY_TRAIN_HEALTH_CHECK_INTERVAL_S": "0.5"}


def _group_of_head(gcs_port: int) -> int:
    """The process group of the `ray start --head` listening on `gcs_port`."""
    listing = subprocess.run(["ps", "-ww", "-eo", "pid=,pgid=,args="], capture_output=True, text=True,
                             check=True).stdout
    for line in listing.splitlines():
        _, pgid, args = line.split(maxsplit=2)
        if "ray start --head" in args and f"--port={gcs_port}" in args:
            return int(pgid)
    raise AssertionError(f"no `ray start --head --port={gcs_port}` among the processes")


@pytest.mark.integration
def test_a_stopped_local_head_leaves_no_process_and_frees_its_port():
    with local_head(num_cpus=1) as head:
        port = int(head.address.rsplit(":", 1)[1])
        group = _group_of_head(port)
        members = subprocess.run(["pgrep", "-g", str(group)], capture_output=True, text=True).stdout.split()
        assert len(members) > 3  # the head, its GCS, raylet, dashboard, ...
    # No process of the group is left once init has reaped the last ones killed (zombies count for killpg).
    deadline = time.monotonic() + 15
    while time.monotonic() < deadline:
        try:
            os.killpg(group, 0)
        except ProcessLookupError:
            break
        time.sleep(0.2)
    with pytest.raises(ProcessLookupError):
        os.killpg(group, 0)
    with socket.socket() as s:
        s.bind(("127.0.0.1", port))  # the GCS port is free again
    assert head.log.is_file() and "ray start" not in head.log.name
