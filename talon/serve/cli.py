"""`talon serve`: run the pose service on the local Ray (or the cluster in `RAY_ADDRESS`) until Ctrl-C."""

from __future__ import annotations

import argparse
import time

from talon.serve.options import ServeOptions


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--model", required=True, help="models:/talon@champion, models:/talon/3 or a checkpoint folder")
    p.add_argument("--host", default="127.0.0.1", help="HTTP bind address (loopback unless you mean otherwise)")
    p.add_argument("--port", type=int, default=8000)
    p.add_argument("--replicas", type=int, default=1)
    p.add_argument("--cpus-per-replica", type=float, default=1.0)
    p.add_argument("--tracking-uri", help="MLflow tracking URI for models:/ URIs (default MLFLOW_TRACKING_URI)")
    p.add_argument("--backbone-weights", help="override the checkpoint's backbone weights path")
    p.add_argument("--max-frames", type=int, default=64, help="frames per request")
    p.add_argument("--max-payload-mb", type=float, default=50.0, help="request body limit (MB)")
    p.add_argument("--max-batch-clips", type=int, default=16, help="model windows per forward pass")


def run(args: argparse.Namespace) -> int:
    from ray import serve

    from talon.serve.deployment import pose_app
    from talon.train.session import connect

    options = ServeOptions(model=args.model, replicas=args.replicas, cpus_per_replica=args.cpus_per_replica,
                           tracking_uri=args.tracking_uri, backbone_weights=args.backbone_weights,
                           max_frames=args.max_frames, max_payload_mb=args.max_payload_mb,
                           max_batch_clips=args.max_batch_clips,
                           max_ongoing_requests=max(16, args.max_batch_clips))
    connect()
    serve.start(http_options={"host": args.host, "port": args.port})
    serve.run(pose_app(options), name="talon", route_prefix="/")
    print(f"TALON pose service on http://{args.host}:{args.port} (POST /v1/pose, docs at /docs); Ctrl-C stops it",
          flush=True)
    try:
        while True:
            time.sleep(3600)
    except KeyboardInterrupt:
        serve.shutdown()
    return 0
