"""`connect()`'s local Ray: its tasks reach the state API even when Ray's address file names a dead cluster, and
see the local machine's Ray Train settings."""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
from pathlib import Path

CLEAN_ENV = {k: v for k, v in os.environ.items() if k not in ("RAY_ADDRESS", "RAY_API_SERVER_ADDRESS")}

# A task that queries the state API as Ray Train's placement-group cleaner does (address auto-detected).
SCRIPT = """
import ray
from talon.cluster.session import connect
connect(num_cpus=1)

@ray.remote(num_cpus=0)
def nodes() -> int:
    from ray.util.state import list_nodes
    return len(list_nodes(timeout=20))

@ray.remote(num_cpus=0)
def train_env() -> str:
    import os
    return ",".join(os.environ.get(k, "unset") for k in
                    ("RAY_TRAIN_ENABLE_PREEMPTION_WATCHER", "RAY_TRAIN_HEALTH_CHECK_INTERVAL_S"))

print("nodes", ray.get(nodes.remote(), timeout=120))
print("train env", ray.get(train_env.remote(), timeout=120))
"""


def test_tasks_find_the_state_api_despite_a_stale_cluster_address_file() -> None:
    # A stopped `ray start` leaves `<tmp>/ray/ray_current_cluster` behind (the demo's head does). Without the
    # state API's address in the job's environment a task reads that file and times out on a GCS that is gone.
    with tempfile.TemporaryDirectory(dir="/tmp", prefix="rt") as tmp:  # short: Ray's socket paths must fit
        (Path(tmp) / "ray").mkdir()
        (Path(tmp) / "ray" / "ray_current_cluster").write_text("192.0.2.1:6379")  # TEST-NET-1: nobody there
        proc = subprocess.run([sys.executable, "-c", SCRIPT], env={**CLEAN_ENV, "RAY_TMPDIR": tmp},
                              capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-4000:]
    assert "nodes 1" in proc.stdout
    assert "train env 0,0.5" in proc.stdout  # the local Ray's Train settings (`head.LOCAL_TRAIN_ENV`)
    assert "Timed out while waiting for GCS" not in proc.stderr

