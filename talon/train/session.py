"""Connecting to Ray: the cluster a job was submitted to, or a local Ray started in-process."""

from __future__ import annotations

import os

import ray

from talon.signals import keep_handlers
from talon.train.head import LOCAL_CPUS


def connect(num_cpus: int = LOCAL_CPUS) -> None:
    """`ray.init` against `RAY_ADDRESS` (set by `ray job submit`) or a new local instance."""
    if ray.is_initialized():
        return
    with keep_handlers():  # SIGTERM stops a command cleanly (talon.signals), not through Ray's stack dump
        if os.environ.get("RAY_ADDRESS"):
            ray.init(log_to_driver=True)
        else:
            # The dashboard serves the state API that Ray Train's controller polls; bind it to loopback.
            # `address="local"`: always a new instance, never a `ray start` cluster that /tmp/ray names (possibly
            # one that died and left the file behind).
            ray.init(address="local", num_cpus=num_cpus, include_dashboard=True, dashboard_host="127.0.0.1",
                     log_to_driver=True, _node_ip_address="127.0.0.1")
