"""Connecting to Ray: the cluster a job was submitted to, or a local Ray started in-process."""

from __future__ import annotations

import os

import ray

from talon.cli.signals import keep_handlers
from talon.cluster.head import LOCAL_CPUS, free_port, local_train_env
from talon.cluster.network import check_listening

API_SERVER_ENV = "RAY_API_SERVER_ADDRESS"  # read by Ray's state API client before any address file


def connect(num_cpus: int = LOCAL_CPUS) -> None:
    """`ray.init` against `RAY_ADDRESS` (set by `ray job submit`) or a new local instance."""
    if ray.is_initialized():
        return
    with keep_handlers():  # SIGTERM stops a command cleanly (talon.cli.signals), not through Ray's stack dump
        if os.environ.get("RAY_ADDRESS"):
            check_listening(os.environ["RAY_ADDRESS"], "RAY_ADDRESS", "start a cluster there (`ray start --head`) "
                            "or unset it to run on a local Ray")
            ray.init(log_to_driver=True)
        else:
            # The dashboard serves the state API that Ray Train's controller polls; bind it to loopback.
            # `address="local"`: always a new instance, never a `ray start` cluster that /tmp/ray names (possibly
            # one that died and left the file behind). Ray Train's placement-group cleaner finds the state API
            # through that same file unless `RAY_API_SERVER_ADDRESS` names it: with a stale file (any stopped
            # `ray start`, the demo's head included) its thread died on "Timed out while waiting for GCS",
            # printing a traceback into every run. So the dashboard's port is chosen here and named to the job.
            # Both reach every worker through this process's environment, which the node started here (and so
            # each of its workers) inherits: a job `runtime_env` would do the same, but the raylet then starts
            # every actor (Train's controller and workers, Ray Data's loaders) in a new process for that
            # environment instead of handing it one of the workers it started idle with the node.
            port = free_port()
            os.environ.update({**local_train_env(), API_SERVER_ENV: f"http://127.0.0.1:{port}"})
            ray.init(address="local", num_cpus=num_cpus, include_dashboard=True, dashboard_host="127.0.0.1",
                     dashboard_port=port, log_to_driver=True, _node_ip_address="127.0.0.1")
