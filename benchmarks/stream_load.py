"""Streaming figures (`WS /v1/stream`): the token cache's speed-up against its ideal, one frame's cost in process
(prefix + suffix + PnP), and N concurrent streams at a frame rate from loopback on Ray Serve (per-frame latency
p50 / p99, frames late, errors, and the replica's own per-frame time against the in-process cost).

Cache speed-up: per frame, the uncached session runs all `n` blocks on `T` frames and the cached one the first
`n - L` blocks on one frame plus the last `L` on `T`, so the ideal ratio in block-frames is
`T n / ((n - L) + T L)`; the decoder, DSNT and PnP are outside it. Both sessions decode only the window's last
position and run the last block's attention and MLP (the cells are pre-MHSA) on it and the `k // 2` frames the
decoder's temporal convolution reads (`TalonModel.suffix`'s `tail`), so each skips `c = T - 1 - k // 2` of the
last block's frames; "ideal, cut" counts that as whole block-frames, `(T n - c) / ((n - L) + T L - c)`, which is
the larger ratio. Measured on `talon.inference.online.OnlineSession`, the code the stream
runs, as the median seconds per frame in steady state (the window full), the two sessions pushed in turns: the
whole frame, and its network stages alone (`prefix` + `model`: the forward units the ideal counts, without the
crop's resampling and PnP that both sessions pay alike); "of ideal" and "of it" are the network stages'
speed-up over each ideal.

Models have RANDOM weights (the architecture sets the cost); frames are synthetic JPEGs (procedural spacecraft),
each sent with its true box so the replica does the reference's work per frame (`--track`: only the first box,
then tracked; a random model loses the track and detects every frame again, which costs a full-frame pass).

    python benchmarks/stream_load.py                    # cache: tiny, ViT-S/16 L=2 and 8 at 512; load: tiny, 4 x 10 fps
    python benchmarks/stream_load.py --streams 8 --fps 5 --seconds 60
    python benchmarks/stream_load.py --cache-presets tiny --vits-size 224
    python benchmarks/stream_load.py --cache-presets tiny --track    # tracking and re-detection under load
    python benchmarks/stream_load.py --smoke-test       # small frames, a few seconds of load

Replica overhead, two references. First the in-process cost (prefix + suffix + PnP), timed in this process after
the streams, while the replica still runs (the same Ray background). With one stream, the replica idles between
its frames for about `1 / fps` less its median time per frame, and idle gaps slow a pass here (waking the second
core), so the whole frame is also timed after that gap, in turns with it back to back; with several streams,
whose frames come in bursts and share passes, no such gap is defined and only the parts back to back are. It also
holds how fast the same passes run in the replica's process and how fast this shared machine is at another
minute. Second the replica's own passes of the same frames (`/healthz` `model_calls.pass_ms`: prefix and suffix
timed around the network call on the model thread, plus the frames' PnP), which sets the stream's stages against
the compute they wrap at the same moment: what remains is the hand-off, crop and bookkeeping (and, under load,
the wait behind other passes).

Joins the Ray of `RAY_ADDRESS` when set, else starts one in-process; Serve binds 127.0.0.1 on a free port.
"""

from __future__ import annotations

import argparse
import base64
import json
import statistics
import tempfile
import time
import urllib.request
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
import torch
from _timing import median_seconds, medians_in_turns

from talon.cluster.head import free_port
from talon.config.schema import load_config
from talon.data.formats import read_dataset
from talon.data.synthetic import SynthConfig, generate
from talon.inference import PoseEstimator, join_tokens
from talon.inference.online import OnlineSession
from talon.inference.source import random_init_checkpoint
from talon.model.pose import recover_poses
from talon.model.precision import describe
from talon.serve.client import StreamClient
from talon.serve.requests import decode_image

CACHE_CELLS = {"tiny": ("tiny_cpu", {}), "vits16-L2": ("vits16_paper", {"model.adapter.depth": 2}),
               "vits16-L8": ("vits16_paper", {"model.adapter.depth": 8})}


def _camera_json(camera) -> dict:
    return {"K": camera.K.tolist(), "dist": camera.dist.tolist(), "width": camera.width, "height": camera.height}


def frame_cost(estimator: PoseEstimator, images: list[np.ndarray], camera, box: np.ndarray, repeats: int,
               gap: float | None = None) -> dict[str, float]:
    """Median seconds of one steady-state frame, in process: the session with and without the cache (whole push,
    and its network stages `prefix` + `model` alone, the forward units the ideal counts), pushed in turns so that
    the machine's drift falls on both alike, and the cached frame's parts (one frame's prefix, the window's
    suffix, PnP). With `gap`, also those three parts as one frame, in turns: right after the previous frame
    (`frame`) and after `gap` idle seconds (`paced`)."""
    sessions = {name: OnlineSession(estimator, camera, cache=name == "cached", track=False)
                for name in ("cached", "uncached")}
    for session in sessions.values():
        for image in images[: estimator.clip_len + 1]:  # fill the window, then one untimed steady-state frame
            session.push(image, box)
    times: dict[str, list[float]] = {}
    for i in range(repeats):
        for name, session in sessions.items():
            start = time.perf_counter()
            frame = session.push(images[i % len(images)], box)
            times.setdefault(name, []).append(time.perf_counter() - start)
            times.setdefault(f"{name} network", []).append(frame.timings.get("prefix", 0.0) + frame.timings["model"])
    out = {name: statistics.median(values) for name, values in times.items()}
    session = sessions["cached"]
    seen = list(session.window)
    x = estimator.model_input(seen[-1].crop.warp(images[0])[None, None])
    split = session.split
    assert split is not None
    tokens = join_tokens([s.tokens for s in seen])  # (1, T, L, D), joined once: the timed suffix gets it whole
    window = split.suffix(tokens)
    out["prefix"] = median_seconds(lambda: split.prefix(x), repeats, 1)
    out["suffix"] = median_seconds(lambda: split.suffix(tokens), repeats, 1)

    def pnp() -> object:
        return recover_poses(window.coords[0, -1:], [seen[-1].crop], camera, estimator.keypoints.points,
                             window.confidence[0, -1:])

    def one_frame() -> object:
        return split.prefix(x), split.suffix(tokens), pnp()

    out["pnp"] = median_seconds(pnp, repeats, 1)
    if gap is not None:
        out |= medians_in_turns({"frame": one_frame, "paced": one_frame}, repeats, 1,
                                pause={"frame": 0.0, "paced": gap})
    return out


def cache_table(names: list[str], root: Path, work: Path, vits_size: int, repeats: int) -> None:
    ds = read_dataset(root, "spades", "train")
    seq = ds.sequences[0]
    images = [decode_image(f.image.read_bytes(), "frame", seq.camera) for f in seq.frames]
    box = np.asarray(seq.frames[0].bbox)
    print(f"{'cell':<11}{'S':>5}{'T':>3}{'n':>4}{'L':>3}  {'uncached':>9}{'cached':>9}{'speed-up':>9}"
          f"{'network':>9}{'ideal':>7}{'of ideal':>9}{'ideal, cut':>11}{'of it':>7}  {'prefix':>8}{'suffix':>8}"
          f"{'pnp':>7}"
          f"  (s per frame, median of {repeats}; speed-up of the whole frame and of its network stages, which the "
          "ideal counts)")
    for name in names:
        preset, overrides = CACHE_CELLS[name]
        overrides = {**overrides, **({"data.image_size": vits_size} if preset == "vits16_paper" else {})}
        cfg = load_config(preset, overrides)
        folder = random_init_checkpoint(work / f"{name}-checkpoint", cfg, ds.keypoints)
        estimator = PoseEstimator.from_checkpoint(folder)
        cost = frame_cost(estimator, images, seq.camera, box, repeats)
        t, n, depth = cfg.data.clip_len, cfg.model.backbone.depth, cfg.model.adapter.depth
        ideal = t * n / ((n - depth) + t * depth)
        cut = t - min(t, 1 + cfg.model.decoder.temporal_kernel // 2)
        ideal_cut = (t * n - cut) / ((n - depth) + t * depth - cut)
        speedup = cost["uncached"] / cost["cached"]
        network = cost["uncached network"] / cost["cached network"]
        print(f"{name:<11}{cfg.data.image_size:>5}{t:>3}{n:>4}{depth:>3}  {cost['uncached']:>9.4f}"
              f"{cost['cached']:>9.4f}{speedup:>8.2f}x{network:>8.2f}x{ideal:>6.2f}x{network / ideal:>8.0%}"
              f"{ideal_cut:>10.2f}x{network / ideal_cut:>6.0%}  {cost['prefix']:>8.4f}{cost['suffix']:>8.4f}"
              f"{cost['pnp']:>7.4f}", flush=True)


def one_stream(url: str, camera: dict, frames: list[bytes], boxes: list[list[float]], track: bool, fps: float,
               seconds: float) -> dict[str, list]:
    """Send frames at `fps` for `seconds` (each after the previous answer): each with its box (base64 JSON, so
    every frame is cropped from its box, the work the in-process reference times) or, with `track`, as binary
    messages tracked from the first frame's box. Returns latencies (s), frames sent late (their slot had
    passed), errors, and the replica's own milliseconds per stage of each frame."""
    latencies, late, errors, server = [], 0, [], []
    payloads = frames if track else [base64.b64encode(f).decode() for f in frames]
    with StreamClient(url, camera, box=boxes[0]) as stream:
        start = time.perf_counter()
        i = 0
        while time.perf_counter() - start < seconds:
            slot = start + i / fps
            wait = slot - time.perf_counter()
            if wait > 0:
                time.sleep(wait)
            else:
                late += 1
            sent = time.perf_counter()
            k = i % len(frames)
            answer = stream.send(payloads[k], None if track else boxes[k])
            latencies.append(time.perf_counter() - sent)
            if answer["type"] == "error":
                errors.append(answer["error"])
            else:
                server.append(answer["timings_ms"])
            i += 1
    return {"latencies": latencies, "late": [late], "errors": errors, "server": server}


def load(root: Path, work: Path, args: argparse.Namespace, port: int) -> None:
    from ray import serve

    from talon.serve import pose_app
    from talon.serve.options import ServeOptions

    cfg = load_config("tiny_cpu")
    ds = read_dataset(root, "spades", "train")
    seq = ds.sequences[0]
    frames = [f.image.read_bytes() for f in seq.frames]
    folder = random_init_checkpoint(work / "load-checkpoint", cfg, ds.keypoints)
    torch.set_num_threads(int(args.cpus))
    estimator = PoseEstimator.from_checkpoint(folder)
    images = [decode_image(f, "frame", seq.camera) for f in frames]
    options = ServeOptions(model=str(folder), cpus_per_replica=args.cpus, stream_max_sessions=max(8, args.streams))
    serve.run(pose_app(options), name="stream", route_prefix="/")
    url = f"http://127.0.0.1:{port}"
    camera = _camera_json(seq.camera)
    boxes = [list(map(float, f.bbox)) for f in seq.frames]
    with ThreadPoolExecutor(args.streams) as pool:
        parts = list(pool.map(lambda _: one_stream(url, camera, frames, boxes, args.track, args.fps,
                                                        args.seconds),
                              range(args.streams)))
    with urllib.request.urlopen(f"{url}/healthz", timeout=30) as reply:
        calls = json.load(reply)["model_calls"]
    latencies = np.array([x for p in parts for x in p["latencies"]]) * 1000
    server = [x for p in parts for x in p["server"]]
    whole = statistics.median(sum(t.values()) for t in server)
    idle = 1 / args.fps - whole / 1000  # one stream: the replica's idle time between frames (module docstring)
    gap = idle if args.streams == 1 and idle > 0 else None
    cost = frame_cost(estimator, images, seq.camera, np.asarray(seq.frames[0].bbox), args.repeats, gap=gap)
    serve.delete("stream")
    errors = [e for p in parts for e in p["errors"]]
    p50, p99 = np.percentile(latencies, [50, 99])
    print(f"load: {args.streams} streams x {args.fps:g} fps for {args.seconds:g} s, tiny preset (RANDOM weights), "
          f"{seq.camera.width}x{seq.camera.height} JPEGs ({'tracked' if args.track else 'each with its box'}), one "
          f"replica of {args.cpus:g} CPUs", flush=True)
    print(f"  {len(latencies)} frames answered, {len(errors)} errors, {sum(p['late'][0] for p in parts)} sent late "
          f"(their slot had passed); per-frame latency p50 {p50:.1f} ms, p99 {p99:.1f} ms", flush=True)
    stages = {k: statistics.median(t.get(k, 0.0) for t in server) for k in ("decode", "crop", "prefix", "model", "pnp")}
    inference = statistics.median(sum(v for k, v in t.items() if k != "decode") for t in server)
    print("  replica per frame, median ms: " + ", ".join(f"{k} {v:.1f}" for k, v in stages.items()), flush=True)
    print(f"  replica per frame without decoding (crop + prefix + model + pnp) {inference:.1f} ms, with it "
          f"{whole:.1f} ms", flush=True)
    references = ({"back to back": cost["frame"], f"after {1000 * gap:.1f} ms idle": cost["paced"]} if gap is not None
                  else {"back to back": cost["prefix"] + cost["suffix"] + cost["pnp"]})
    print("  the replica's per frame over the in-process one frame's prefix + suffix + PnP (target <= 1.2):",
          flush=True)
    for label, ref in references.items():
        print(f"    {label} {1000 * ref:.1f} ms: without decoding {inference / 1000 / ref:.2f}, with it "
              f"{whole / 1000 / ref:.2f}", flush=True)
    print(f"  model calls on the replica's shared network: {calls['served']} from the sessions in {calls['batches']} "
          f"batched passes ({calls['served'] / max(1, calls['batches']):.2f} per pass)", flush=True)
    passes = calls["pass_ms"]
    own = passes.get("prefix", 0.0) + passes.get("suffix", 0.0) + stages["pnp"]
    print("  the replica's own passes, median ms: " + ", ".join(f"{k} {v:.1f}" for k, v in passes.items())
          + f"; per frame without decoding against its own prefix + suffix passes + PnP ({own:.1f} ms): "
          f"{inference / own:.2f}", flush=True)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--cache-presets", nargs="*", default=list(CACHE_CELLS), choices=sorted(CACHE_CELLS))
    parser.add_argument("--vits-size", type=int, default=512, help="crop side of the ViT-S/16 cells")
    parser.add_argument("--streams", type=int, default=4)
    parser.add_argument("--fps", type=float, default=10.0)
    parser.add_argument("--seconds", type=float, default=30.0, help="how long each stream sends")
    parser.add_argument("--track", action="store_true",
                        help="send binary frames tracked from the first box (with RANDOM weights the track is lost "
                             "and each frame is detected again) instead of each frame with its box")
    parser.add_argument("--cpus", type=float, default=2.0, help="CPUs (and torch threads) of the one replica")
    parser.add_argument("--repeats", type=int, default=7, help="repeats of each in-process median")
    parser.add_argument("--smoke-test", action="store_true", help="tiny only, small frames, 3 s of 2 streams")
    args = parser.parse_args()
    width, height = 1280, 720
    if args.smoke_test:
        args.cache_presets, args.streams, args.seconds, args.repeats, args.cpus = ["tiny"], 2, 3.0, 3, 1.0
        width, height = 320, 180

    from ray import serve

    from talon.cluster.session import connect

    print(describe("auto", torch.device("cpu")), f"torch {torch.__version__}, {torch.get_num_threads()} threads")
    with tempfile.TemporaryDirectory() as tmp:
        root = generate(Path(tmp) / "data", SynthConfig(format="spades", sequences=3, frames=12, width=width,
                                                        height=height, seed=0), progress=False)
        cache_table(args.cache_presets, root, Path(tmp), args.vits_size, args.repeats)
        connect()
        port = free_port()
        serve.start(http_options={"host": "127.0.0.1", "port": port})
        try:
            load(root, Path(tmp), args, port)
        finally:
            serve.shutdown()


if __name__ == "__main__":
    main()
