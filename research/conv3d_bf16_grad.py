"""How often torch's own `nn.Conv3d` of kernel `(k, 1, 1)` (zero-padded in time, as the adapters' and the
decoder's temporal convolutions) gets its weight gradient wrong under CPU bf16 autocast, per clip length T,
against the same convolution in fp32. The finding behind `talon/model/temporal.py`.

    python research/conv3d_bf16_grad.py                      # kernels 3 and 5, T 1-8, dense and depthwise

A try is wrong when the bf16 weight gradient is off by more than `--tolerance` of the fp32 one's largest entry, or
not finite. Random inputs and upstream gradients: 2 clips of 64 channels, 8 x 8 positions, one thread.
"""

from __future__ import annotations

import argparse
import math

import torch
from torch import nn


def wrong_tries(kernel: int, frames: int, groups: int, tries: int, tolerance: float) -> tuple[int, float]:
    """(tries whose bf16 weight gradient is wrong, the largest |bf16 - fp32| over the fp32 one's largest entry)."""
    wrong, worst = 0, 0.0
    for seed in range(tries):
        torch.manual_seed(seed)
        conv = nn.Conv3d(64, 64, (kernel, 1, 1), padding=(kernel // 2, 0, 0), groups=groups)
        x, g = torch.randn(2, 64, frames, 8, 8), torch.randn(2, 64, frames, 8, 8)
        with torch.autocast("cpu", dtype=torch.bfloat16):
            conv(x).float().backward(g)
        got, conv.weight.grad = conv.weight.grad, None
        conv(x).backward(g)
        want = conv.weight.grad
        error = float((got - want).abs().max() / want.abs().max())
        wrong += not (torch.isfinite(got).all() and error <= tolerance)
        worst = max(worst, error if math.isfinite(error) else math.inf)
    return wrong, worst


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--tries", type=int, default=10)
    parser.add_argument("--tolerance", type=float, default=0.05)
    args = parser.parse_args()
    torch.set_num_threads(1)
    print(f"torch {torch.__version__}, CPU capability {torch.backends.cpu.get_cpu_capability()}; wrong tries of "
          f"{args.tries} (largest relative error)")
    for kernel in (3, 5):
        for groups, form in ((1, "dense"), (64, "depthwise")):
            cells = [wrong_tries(kernel, t, groups, args.tries, args.tolerance) for t in range(1, 9)]
            print(f"kernel {kernel} {form:>9}: " + "  ".join(f"T{t} {n} ({e:.2g})" for t, (n, e) in
                                                            enumerate(cells, start=1)))


if __name__ == "__main__":
    main()
