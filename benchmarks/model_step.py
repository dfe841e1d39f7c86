"""Seconds per clip of the TALON model: forward and forward + backward, full model vs suffix only.

Backbones ViT-S/16 and ViT-B/16 with RANDOM weights (the architecture, not the checkpoint, sets the cost),
adapter depths L, in the precisions asked for (default `auto`: what training would pick on this machine, see
`talon.model.precision`; `fp32 bf16` measures both). "suffix" starts from cached prefix tokens (the blocks before the
first adapter are skipped), as a training loop with a token cache would. Forward runs in `eval()` under
`torch.no_grad()`; forward + backward runs in `train()` with the full loss (token loss on) and `backward()`.
Each cell is also given as a share of this machine's GEMM peak in the precision it ran in, measured in the same
run first (`_peak.py`): the cell's FLOPs (torch's FLOP counter) per second over the peak.

    python benchmarks/model_step.py                       # 512 x 512, T = 8, B = 1, L in {2, 4, 8}
    python benchmarks/model_step.py --repeats 1 --depths 8
    python benchmarks/model_step.py --smoke-test          # tiny config, seconds
"""

from __future__ import annotations

import argparse
from collections.abc import Iterator

import torch
from _peak import count_flops, gemm_peak
from _timing import median_seconds

from talon.config.schema import LossConfig, ModelConfig, load_config
from talon.model import TalonModel, build_model
from talon.model.losses import talon_loss
from talon.model.precision import autocast, describe, resolve_precision

NUM_KEYPOINTS = 11
CPU = torch.device("cpu")
PRESETS = {"vits16": "vits16_paper", "vitb16": "vitb16_paper", "tiny": "tiny_cpu"}


def _sync(device: torch.device) -> None:
    """Wait for the device's queued work, so that a timing covers it (CUDA runs asynchronously)."""
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def _cases(args: argparse.Namespace) -> Iterator[tuple[str, int, ModelConfig]]:
    for backbone in args.backbones:
        for depth in args.depths:
            overrides = {"model.adapter.depth": depth, "model.backbone.weights": None}  # the cost, not the weights
            yield backbone, depth, load_config(PRESETS[backbone], overrides).model


def measure(model: TalonModel, clip: torch.Tensor, precision: str, mode: str, repeats: int,
            warmup: int, device: torch.device = CPU) -> tuple[float, float, int, int]:
    """(forward, forward + backward) seconds per clip for one configuration on `device` (where `model` and
    `clip` are), and the FLOPs per clip of each."""
    batch, frames = clip.shape[:2]
    keypoints = torch.rand(batch, frames, NUM_KEYPOINTS, 2, device=device) * 1.6 - 0.8
    visibility = torch.ones(batch, frames, NUM_KEYPOINTS, dtype=torch.bool, device=device)
    with autocast(precision, device):
        tokens = model.prefix(clip) if mode == "suffix" else None

    def run() -> object:
        return model.suffix(tokens) if tokens is not None else model(clip)

    def forward() -> None:
        model.eval()
        with torch.no_grad(), autocast(precision, device):
            run()
        _sync(device)

    def step() -> None:
        model.train()
        model.zero_grad(set_to_none=True)
        with autocast(precision, device):
            loss = talon_loss(run(), keypoints, visibility, LossConfig(), tok_weight=0.3)
        loss.total.backward()
        _sync(device)

    flops = (count_flops(forward) // batch, count_flops(step) // batch)
    return (median_seconds(forward, repeats, warmup) / batch, median_seconds(step, repeats, warmup) / batch, *flops)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--size", type=int, default=512, help="crop size S (multiple of 16)")
    parser.add_argument("--frames", type=int, default=8, help="clip length T")
    parser.add_argument("--batch", type=int, default=1)
    parser.add_argument("--repeats", type=int, default=3, help="timed runs per cell (median reported)")
    parser.add_argument("--warmup", type=int, default=1, help="untimed runs per cell")
    parser.add_argument("--backbones", nargs="+", default=["vits16", "vitb16"], choices=sorted(PRESETS))
    parser.add_argument("--depths", nargs="+", type=int, default=[2, 4, 8])
    parser.add_argument("--precisions", nargs="+", default=["auto"], choices=["auto", "fp32", "bf16"])
    parser.add_argument("--modes", nargs="+", default=["full", "suffix"], choices=["full", "suffix"])
    parser.add_argument("--smoke-test", action="store_true", help="tiny config, 32 x 32, T = 2, one repeat")
    args = parser.parse_args(argv)
    print(describe("auto", CPU))
    args.precisions = list(dict.fromkeys(resolve_precision(p, CPU) for p in args.precisions))
    if args.smoke_test:
        args.size, args.frames, args.repeats, args.warmup = 32, 2, 1, 0
        args.backbones, args.depths = ["tiny"], [2]

    print(f"TALON model step, RANDOM backbone weights; S={args.size}, T={args.frames}, B={args.batch}, "
          f"{NUM_KEYPOINTS} keypoints, torch {torch.__version__}, {torch.get_num_threads()} threads; "
          f"median of {args.repeats}, {args.warmup} warm-up")
    peaks = {p: gemm_peak(p, repeats=args.repeats, max_n=512 if args.smoke_test else 4096) for p in args.precisions}
    print("GEMM peak (same run): " + ", ".join(f"{p} {rate / 1e12:.3f} TFLOP/s at n={n}" for p, (rate, n) in
                                                peaks.items()))
    header = (f"{'backbone':<9}{'L':>3}  {'precision':<10}{'mode':<8}{'forward s/clip':>16}{'fwd+bwd s/clip':>16}"
              f"{'fwd GFLOP':>11}{'fwd % peak':>12}{'step % peak':>13}")
    print(header)
    print("-" * len(header))
    torch.manual_seed(0)
    clip = torch.rand(args.batch, args.frames, 3, args.size, args.size)
    for backbone, depth, cfg in _cases(args):
        model = build_model(cfg, NUM_KEYPOINTS)
        for precision in args.precisions:
            for mode in args.modes:
                fwd, step, fwd_flops, step_flops = measure(model, clip, precision, mode, args.repeats, args.warmup)
                peak = peaks[precision][0]
                print(f"{backbone:<9}{depth:>3}  {precision:<10}{mode:<8}{fwd:>16.3f}{step:>16.3f}"
                      f"{fwd_flops / 1e9:>11.2f}{100 * fwd_flops / fwd / peak:>12.1f}"
                      f"{100 * step_flops / step / peak:>13.1f}", flush=True)


if __name__ == "__main__":
    main()
