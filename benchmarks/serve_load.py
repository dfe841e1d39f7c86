"""Pose-service figures: where the time of one 8-frame clip goes (decode, crop, model, PnP, serialisation,
in-process), its end-to-end latency over HTTP on Ray Serve and the ratio end-to-end / (model + PnP), then
p50 / p99 latency and throughput under concurrent load from loopback (50 requests from 8 clients).

Models have RANDOM weights: a checkpoint folder is written from a randomly initialised model with
`save_checkpoint` (the architecture, not the weights, sets the cost). Frames are synthetic 1280 x 720 JPEGs
(procedural spacecraft) posted as JSON with their true boxes, so each request is one model pass. Presets: the
tiny CPU preset (128 x 128, T = 4, two windows per clip) and ViT-S/16 at 512 (T = 8, one window).

    python benchmarks/serve_load.py                         # tiny and vits16 at 512, one replica of 2 CPUs
    python benchmarks/serve_load.py --presets tiny --requests 100 --clients 16
    python benchmarks/serve_load.py --smoke-test            # tiny, small frames, a few requests (seconds)

Joins the Ray of `RAY_ADDRESS` when set, else starts one in-process; Serve binds 127.0.0.1 on a free port.
"""

from __future__ import annotations

import argparse
import base64
import json
import statistics
import tempfile
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import httpx
import numpy as np
import torch

from talon.cluster.head import free_port
from talon.config.schema import load_config
from talon.data.formats import read_dataset
from talon.data.synthetic import SynthConfig, generate
from talon.inference import PoseEstimator
from talon.inference.source import random_init_checkpoint
from talon.serve.deployment import response_body
from talon.serve.requests import decode_frames

PRESETS = {"tiny": ("tiny_cpu", {}), "vits16": ("vits16_paper", {"data.image_size": 512})}


def _median_ms(values: list[float]) -> float:
    return 1000.0 * statistics.median(values)


def breakdown(estimator: PoseEstimator, frames: list[bytes], camera, boxes: np.ndarray, repeats: int,
              threads: int) -> dict[str, float]:
    """Median milliseconds per stage for one clip, in this process (the replica runs the same code, decoding on
    its `threads` CPUs; `decode_1` is the same decode on one thread)."""
    stages: dict[str, list[float]] = {k: [] for k in ("decode_1", "decode", "crop", "model", "pnp", "serialise")}
    for _ in range(repeats):
        start = time.perf_counter()
        decode_frames(frames, camera, 1)
        stages["decode_1"].append(time.perf_counter() - start)
        start = time.perf_counter()
        images = decode_frames(frames, camera, threads)
        decode_s = time.perf_counter() - start
        estimate = estimator.estimate_sync(images, camera, boxes)
        start = time.perf_counter()
        json.dumps(response_body(estimate, {"name": "bench", "version": None, "uri": "-"}, decode_s))
        stages["serialise"].append(time.perf_counter() - start)
        stages["decode"].append(decode_s)
        for key in ("crop", "model", "pnp"):
            stages[key].append(estimate.timings[key])
    return {k: _median_ms(v) for k, v in stages.items()}


def load(url: str, body: dict, requests: int, clients: int) -> tuple[list[float], int, float]:
    """`requests` POSTs from `clients` threads: latencies (s), errors, wall seconds."""

    def client(worker: int) -> list[tuple[float, bool]]:
        out = []
        with httpx.Client(timeout=600) as http:
            for _ in range(worker, requests, clients):
                start = time.perf_counter()
                ok = http.post(f"{url}/v1/pose", json=body).status_code == 200
                out.append((time.perf_counter() - start, ok))
        return out

    start = time.perf_counter()
    with ThreadPoolExecutor(clients) as pool:
        rows = [row for part in pool.map(client, range(clients)) for row in part]
    wall = time.perf_counter() - start
    return [s for s, _ in rows], sum(not ok for _, ok in rows), wall


def run_preset(name: str, root: Path, work: Path, args: argparse.Namespace, port: int) -> dict[str, float]:
    """Print and return one preset's figures (milliseconds; `ratio` is end-to-end over model + PnP)."""
    from ray import serve

    from talon.serve import pose_app
    from talon.serve.options import ServeOptions

    preset, overrides = PRESETS[name]
    cfg = load_config(preset, overrides)
    ds = read_dataset(root, "spades", "train")
    seq = ds.sequences[0]
    frames = [f.image.read_bytes() for f in seq.frames[: args.frames]]
    boxes = np.array([f.bbox for f in seq.frames[: args.frames]])
    folder = random_init_checkpoint(work / f"{name}-checkpoint", cfg, ds.keypoints)
    torch.set_num_threads(int(args.cpus))
    device = torch.device("cuda" if args.gpus_per_replica else "cpu")
    estimator = PoseEstimator.from_checkpoint(folder, device=device)
    estimator.warm_up()
    stages = breakdown(estimator, frames, seq.camera, boxes, args.repeats, max(1, int(args.cpus)))
    body = {"frames": [base64.b64encode(f).decode() for f in frames], "boxes": boxes.tolist(),
            "camera": {"K": seq.camera.K.tolist(), "dist": seq.camera.dist.tolist(), "width": seq.camera.width,
                       "height": seq.camera.height}}
    windows = -(-len(frames) // cfg.data.clip_len)
    print(f"{name} ({preset}, RANDOM weights): {len(frames)} frames {seq.camera.width}x{seq.camera.height} -> "
          f"{cfg.data.image_size}x{cfg.data.image_size} crops, T={cfg.data.clip_len} ({windows} windows), boxes "
          f"given, {len(json.dumps(body)) / 1e6:.2f} MB request, torch {args.cpus:.0f} threads", flush=True)
    print(f"  in-process (median of {args.repeats}): "
          + ", ".join(f"{k} {v:.1f} ms" for k, v in stages.items()), flush=True)

    options = ServeOptions(model=str(folder), cpus_per_replica=args.cpus, gpus_per_replica=args.gpus_per_replica,
                           replicas=1, max_frames=max(64, args.frames),
                           max_batch_clips=max(16, 2 * windows), max_ongoing_requests=max(16, 2 * windows))
    serve.run(pose_app(options), name=name, route_prefix="/")
    url = f"http://127.0.0.1:{port}"
    with httpx.Client(timeout=600) as http:
        http.post(f"{url}/v1/pose", json=body).raise_for_status()  # first request through the proxy
        latencies, server = [], []
        for _ in range(args.repeats):
            start = time.perf_counter()
            r = http.post(f"{url}/v1/pose", json=body)
            latencies.append(time.perf_counter() - start)
            r.raise_for_status()
            server.append(r.json()["timings_ms"])
        free_body = {k: v for k, v in body.items() if k != "boxes"}
        start = time.perf_counter()
        http.post(f"{url}/v1/pose", json=free_body).raise_for_status()
        two_pass = time.perf_counter() - start
    e2e = _median_ms(latencies)
    core = stages["model"] + stages["pnp"]
    served = {k: statistics.median(s[k] for s in server) for k in server[0]}
    print(f"  end-to-end over HTTP (sequential, median of {args.repeats}): {e2e:.1f} ms; server-side "
          + ", ".join(f"{k} {v:.1f} ms" for k, v in served.items()), flush=True)
    print(f"  ratio end-to-end / (model + PnP): {e2e / core:.3f} (in-process model + PnP {core:.1f} ms; goal <= 1.15)"
          f"; against the replica's own model + PnP {e2e / (served['model'] + served['pnp']):.3f}", flush=True)
    print(f"  without boxes (two passes), one request: {1000 * two_pass:.1f} ms", flush=True)
    latencies, errors, wall = load(url, body, args.requests, args.clients)
    p50, p99 = np.percentile(np.array(latencies) * 1000, [50, 99])
    print(f"  load: {args.requests} requests from {args.clients} clients: {errors} errors, p50 {p50:.1f} ms, "
          f"p99 {p99:.1f} ms, {args.requests / wall:.2f} requests/s = {args.requests * len(frames) / wall:.1f} "
          f"frames/s over {wall:.1f} s", flush=True)
    serve.delete(name)
    return {**{f"{k}_ms": v for k, v in stages.items()}, "end_to_end_ms": e2e, "ratio": e2e / core,
            "p50_ms": float(p50), "p99_ms": float(p99), "requests_per_s": args.requests / wall, "errors": errors}


def serve_presets(names: list[str], root: Path, work: Path, args: argparse.Namespace) -> list[dict[str, float]]:
    """`run_preset` for each of `names`, in turn, on one Serve instance (127.0.0.1, a free port) on the Ray that
    `connect` joins or starts; Serve is shut down after."""
    from ray import serve

    from talon.cluster.session import connect

    connect()
    port = free_port()
    serve.start(http_options={"host": "127.0.0.1", "port": port})
    try:
        return [run_preset(name, root, work, args, port) for name in names]
    finally:
        serve.shutdown()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--presets", nargs="+", default=["tiny", "vits16"], choices=sorted(PRESETS))
    parser.add_argument("--frames", type=int, default=8, help="frames per request")
    parser.add_argument("--requests", type=int, default=50)
    parser.add_argument("--clients", type=int, default=8)
    parser.add_argument("--repeats", type=int, default=5, help="sequential repeats for the medians")
    parser.add_argument("--cpus", type=float, default=2.0, help="CPUs (and torch threads) of the one replica")
    parser.add_argument("--gpus-per-replica", type=float, default=0.0, help="GPUs of the replica (and the "
                        "in-process model on CUDA)")
    parser.add_argument("--width", type=int, default=1280)
    parser.add_argument("--height", type=int, default=720)
    parser.add_argument("--smoke-test", action="store_true", help="tiny, 320 x 180, a few requests (seconds)")
    args = parser.parse_args()
    if args.smoke_test:
        args.presets, args.frames, args.requests, args.clients, args.repeats = ["tiny"], 6, 6, 2, 2
        args.width, args.height, args.cpus = 320, 180, 1.0

    with tempfile.TemporaryDirectory() as tmp:
        root = generate(Path(tmp) / "data", SynthConfig(format="spades", sequences=3, frames=args.frames,
                                                        width=args.width, height=args.height, seed=0),
                        progress=False)
        serve_presets(args.presets, root, Path(tmp), args)


if __name__ == "__main__":
    main()
