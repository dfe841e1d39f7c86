"""`talon serve`: run the pose service on the local Ray (or the cluster in `RAY_ADDRESS`) until Ctrl-C or
SIGTERM, either of which shuts Serve down and exits 0 (a stopped service is not a failure)."""

from __future__ import annotations

import argparse
import os
import time
import typing

from talon.cli.arguments import port
from talon.cli.signals import Stopped
from talon.config.settings import validated
from talon.inference import DEFAULT_MODEL
from talon.serve.options import ServeOptions

FIELDS = ServeOptions.model_fields
# The `ServeOptions` a command line sets; defaults and help come from the model.
FLAGS = ("backend", "replicas", "cpus_per_replica", "gpus_per_replica", "tracking_uri", "backbone_weights",
         "max_frames", "max_payload_mb", "max_batch_clips", "stream_max_frame_mb", "stream_max_frames", "stream_idle_s",
         "stream_max_sessions")


def _flag_type(name: str) -> type:
    annotation = FIELDS[name].annotation
    if typing.get_origin(annotation) is typing.Literal:
        return type(typing.get_args(annotation)[0])
    return next(t for t in (int, float, str) if annotation is t or t in typing.get_args(annotation))


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--model", default=DEFAULT_MODEL, help=FIELDS["model"].description)
    p.add_argument("--host", default="127.0.0.1", help="HTTP bind address (loopback unless you mean otherwise)")
    p.add_argument("--port", type=port, default=8000, help="HTTP port, 1-65535 (default: %(default)s)")
    for name in FLAGS:
        field = FIELDS[name]
        choices = typing.get_args(field.annotation) if typing.get_origin(field.annotation) is typing.Literal else None
        p.add_argument("--" + name.replace("_", "-"), type=_flag_type(name), default=field.default, choices=choices,
                       help=f"{field.description or name.replace('_', ' ')} (default: %(default)s)")


def options_from_args(args: argparse.Namespace) -> ServeOptions:
    """The validated `ServeOptions` of the flags; a replica takes as many requests as it batches, at least."""
    given = {name: getattr(args, name) for name in FLAGS}
    ongoing = max(FIELDS["max_ongoing_requests"].default, args.max_batch_clips)
    return validated(ServeOptions, {"model": args.model, **given, "max_ongoing_requests": ongoing}, "talon serve")


def run(args: argparse.Namespace) -> int:
    from ray import serve

    from talon.cluster.network import check_bindable
    from talon.cluster.session import connect
    from talon.inference.source import resolve_model
    from talon.serve.deployment import pose_app
    from talon.tracking.runs import check_tracking_uri

    options = options_from_args(args)
    if not os.environ.get("RAY_ADDRESS"):  # on a cluster the HTTP proxies listen on its nodes, not here
        check_bindable(args.host, args.port)
    check_tracking_uri(options.tracking_uri)
    resolve_model(options.model, options.tracking_uri, options.cache_dir, options.backend)  # before Serve starts
    connect()
    try:  # a signal while Serve starts (its replicas may already answer) stops it the same way
        serve.start(http_options={"host": args.host, "port": args.port})
        serve.run(pose_app(options), name="talon", route_prefix="/")
        print(f"TALON pose service on http://{args.host}:{args.port} (POST /v1/pose, WS /v1/stream, viewer at /ui, "
              "docs at /docs); Ctrl-C or SIGTERM stops it", flush=True)
        while True:
            time.sleep(3600)
    except (KeyboardInterrupt, Stopped) as stop:
        serve.shutdown()
        print(f"talon serve: stopped ({stop or 'SIGINT'}); Serve shut down", flush=True)
    return 0
