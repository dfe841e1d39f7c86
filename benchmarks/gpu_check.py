"""The prepared one-shot GPU check (about 8 minutes on one GPU): writes `gpu_check.json` and `gpu_check.md` to OUT.

    python benchmarks/gpu_check.py OUT                               # on a CUDA machine
    python benchmarks/gpu_check.py OUT --device cpu --smoke-test     # the tests' path: tiny sizes, seconds
    benchmarks/device.sh python benchmarks/gpu_check.py "$OUT"       # the lent device machine's command

On the lent device machine (`benchmarks/device.sh`: no Ray there, and none can be carried) the `train` and `serve`
sections report Ray's absence and the others run; a CUDA machine with this project installed runs them all.

Sections, each recorded with its error instead of stopping the others:
- `model`: forward and forward + backward seconds per clip and peak memory, ViT-S/16 and ViT-B/16 (RANDOM
  weights: the architecture sets the cost) at 512 x 512, T = 8, 4 clips, L in {2, 4, 8}, precision `auto`
  (bf16 on a GPU that has it), eager and `torch.compile`;
- `sdpa`: which scaled-dot-product-attention backend runs the backbone's attention (the first of flash,
  memory-efficient, math that accepts its shapes, as torch's dispatcher picks);
- `train`: a 1-GPU `TorchTrainer` run of about 30 steps (NCCL, the real Ray Data clip stream): steps/s and the
  share of step time waiting for data;
- `serve`: pose requests over HTTP against a Serve replica on the GPU: latency against the bare model + PnP.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
import traceback
from collections.abc import Callable
from pathlib import Path
from typing import Any

import torch
from model_step import NUM_KEYPOINTS, PRESETS, measure

from talon.config.schema import load_config
from talon.data.synthetic import SynthConfig, generate
from talon.model import build_model
from talon.model.precision import describe, resolve_precision
from talon.storage.files import atomic_write_json, atomic_write_text

SDPA_ORDER = ("FLASH_ATTENTION", "EFFICIENT_ATTENTION", "MATH")


def section(report: dict[str, Any], name: str, fn: Callable[[], Any]) -> None:
    """Run one section; its result, or its error and traceback, goes into `report[name]`, with its seconds."""
    start = time.perf_counter()
    try:
        report[name] = {"ok": True, "result": fn()}
    except Exception as err:  # a check reports every failure and goes on
        report[name] = {"ok": False, "error": f"{type(err).__name__}: {err}", "traceback": traceback.format_exc()}
    report[name]["seconds"] = round(time.perf_counter() - start, 1)
    print(f"{name}: {'ok' if report[name]['ok'] else report[name]['error']} ({report[name]['seconds']} s)", flush=True)


def peak_memory_mb(device: torch.device) -> float:
    return torch.cuda.max_memory_allocated(device) / 2**20 if device.type == "cuda" else float("nan")


def model_rows(args: argparse.Namespace, device: torch.device) -> list[dict[str, Any]]:
    precision = resolve_precision("auto", device)
    clip = torch.rand(args.batch, args.frames, 3, args.size, args.size, device=device)
    rows = []
    for backbone in args.backbones:
        for depth in args.depths:
            cfg = load_config(PRESETS[backbone], {"model.adapter.depth": depth, "model.backbone.weights": None}).model
            for compiled in args.compile:
                model = build_model(cfg, NUM_KEYPOINTS).to(device)
                if compiled:
                    model = torch.compile(model)
                if device.type == "cuda":
                    torch.cuda.reset_peak_memory_stats(device)
                fwd, step, fwd_flops, step_flops = measure(model, clip, precision, "full", args.repeats, args.warmup,
                                                           device)
                rows.append({"backbone": backbone, "L": depth, "compile": compiled, "precision": precision,
                             "forward_s_per_clip": fwd, "fwd_bwd_s_per_clip": step,
                             "forward_tflops": fwd_flops / fwd / 1e12, "fwd_bwd_tflops": step_flops / step / 1e12,
                             "peak_memory_mb": peak_memory_mb(device)})
                print(f"  {backbone} L={depth} compile={compiled}: forward {fwd:.4f} s/clip, fwd+bwd {step:.4f} s/clip",
                      flush=True)
    return rows


def sdpa_backend(args: argparse.Namespace, device: torch.device) -> dict[str, Any]:
    """Which backend accepts the backbone's attention shapes, in the dispatcher's order of preference."""
    from torch.nn.attention import SDPBackend, sdpa_kernel

    cfg = load_config(PRESETS[args.backbones[0]]).model.backbone
    tokens = 1 + cfg.n_storage_tokens + (args.size // cfg.patch_size) ** 2
    dtype = torch.bfloat16 if resolve_precision("auto", device) == "bf16" else torch.float32
    q = torch.rand(args.batch * args.frames, cfg.num_heads, tokens, cfg.embed_dim // cfg.num_heads, device=device,
                   dtype=dtype)
    accepted = {}
    for name in SDPA_ORDER:
        try:
            with sdpa_kernel(getattr(SDPBackend, name)):
                torch.nn.functional.scaled_dot_product_attention(q, q, q)
            accepted[name] = "ok"
        except RuntimeError as err:
            accepted[name] = str(err).splitlines()[0][:200]
    runs = next((name for name in SDPA_ORDER if accepted[name] == "ok"), None)
    return {"shape": list(q.shape), "dtype": str(dtype), "runs": runs, "backends": accepted}


def train_run(args: argparse.Namespace, device: torch.device, work: Path) -> dict[str, Any]:
    from talon.cluster.session import connect
    from talon.train.driver import TrainJob, fit, start_tracking

    gpu = device.type == "cuda"
    preset = PRESETS[args.backbones[0]]
    overrides = ["optim.epochs=1", "optim.warmup_epochs=0", "train.num_workers=1", f"train.use_gpu={str(gpu).lower()}",
                 "model.backbone.weights=null", f"data.image_size={args.size}", f"data.clip_len={args.frames}",
                 f"train.batch_size={args.batch}"]
    cfg = load_config(preset, overrides)
    data = generate(work / "train-data", SynthConfig(format="spades", sequences=args.train_sequences,
                                                     frames=5 * args.frames, width=640, height=360), progress=False)
    connect()
    job = TrainJob(cfg=cfg, workdir=work, data=data, format="spades", run_name="gpu-check", gpus_per_worker=1.0,
                   cpus_per_worker=args.cpus)
    row = fit(job, *start_tracking(job)).history[-1]
    return {"preset": preset, "steps_per_s": row["train/clips_per_s"] / args.batch,
            "clips_per_s": row["train/clips_per_s"], "data_wait_frac": row["train/data_wait_frac"],
            "precision": describe(cfg.optim.precision, device)}


def serve_check(args: argparse.Namespace, device: torch.device, work: Path) -> dict[str, Any]:
    from serve_load import serve_presets

    data = generate(work / "serve-data", SynthConfig(format="spades", sequences=3, frames=args.frames,
                                                     width=args.width, height=args.height, seed=0), progress=False)
    options = argparse.Namespace(frames=args.frames, repeats=args.repeats, cpus=args.cpus, requests=args.requests,
                                 clients=2, gpus_per_replica=1.0 if device.type == "cuda" else 0.0)
    (result,) = serve_presets([args.serve_preset], data, work, options)
    return result


def markdown(report: dict[str, Any]) -> str:
    lines = [f"# GPU check: {report['device']}", "", f"torch {report['torch']}, precision: {report['precision']}", ""]
    model = report.get("model", {})
    if model.get("ok"):
        lines += ["| backbone | L | compile | forward s/clip | fwd+bwd s/clip | forward TFLOP/s | peak MB |",
                  "|---|---|---|---|---|---|---|"]
        lines += [f"| {r['backbone']} | {r['L']} | {r['compile']} | {r['forward_s_per_clip']:.4f} | "
                  f"{r['fwd_bwd_s_per_clip']:.4f} | {r['forward_tflops']:.2f} | {r['peak_memory_mb']:.0f} |"
                  for r in model["result"]]
    for name in ("sdpa", "train", "serve"):
        part = report.get(name, {})
        lines += ["", f"## {name}", "", "```", json.dumps(part.get("result", part.get("error")), indent=2), "```"]
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("out", type=Path, help="folder for gpu_check.json and gpu_check.md")
    parser.add_argument("--device", default="cuda", choices=["cuda", "cpu"])
    parser.add_argument("--smoke-test", action="store_true", help="the tiny preset at 32 x 32, T = 2, one repeat")
    args = parser.parse_args(argv)
    args.size, args.frames, args.batch, args.repeats, args.warmup = 512, 8, 4, 3, 1
    args.backbones, args.depths, args.compile = ["vits16", "vitb16"], [2, 4, 8], [False, True]
    args.train_sequences, args.cpus, args.requests, args.serve_preset = 32, 4.0, 20, "vits16"  # ~30 train steps
    args.width, args.height = 1280, 720
    if args.smoke_test:
        args.size, args.frames, args.batch, args.repeats, args.warmup = 32, 2, 1, 1, 0
        args.backbones, args.depths, args.compile = ["tiny"], [2], [False]
        args.train_sequences, args.cpus, args.requests, args.serve_preset = 4, 1.0, 2, "tiny"
        args.width, args.height = 320, 180
    device = torch.device(args.device)
    if device.type == "cuda" and not torch.cuda.is_available():
        parser.error("--device cuda: torch sees no CUDA device here (use --device cpu for the smoke test)")
    name = torch.cuda.get_device_name(device) if device.type == "cuda" else "CPU"
    report: dict[str, Any] = {"device": name, "torch": torch.__version__, "precision": describe("auto", device)}
    with tempfile.TemporaryDirectory() as tmp:
        section(report, "model", lambda: model_rows(args, device))
        section(report, "sdpa", lambda: sdpa_backend(args, device))
        section(report, "train", lambda: train_run(args, device, Path(tmp)))
        section(report, "serve", lambda: serve_check(args, device, Path(tmp)))
    atomic_write_json(args.out / "gpu_check.json", report)
    atomic_write_text(args.out / "gpu_check.md", markdown(report))
    print(f"wrote {args.out / 'gpu_check.json'} and {args.out / 'gpu_check.md'}")
    return 0 if all(report[k]["ok"] for k in ("model", "sdpa", "train", "serve")) else 1


if __name__ == "__main__":
    raise SystemExit(main())
