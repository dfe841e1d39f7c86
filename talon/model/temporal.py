"""Convolution along time: a `(k_t, 1, 1)` `Conv3d` on `(B, C, T, H, W)`, zero-padded at the clip ends so frames
stay aligned, that computes in fp32 even under bf16 autocast (the adapters' temporal branch and the decoder's
temporal refinement).

Why fp32: on CPU (torch 2.13.0+cpu, oneDNN) the bf16 weight gradient of this convolution is wrong when the clip is
longer than 1 frame and shorter than the kernel, while its output and input gradient are right.
`research/conv3d_bf16_grad.py` (`results/conv3d_bf16/`; AMD EPYC with AVX-512 BF16) compares it with fp32 on random
clips: off by more than 5 % of its largest entry, up to non-finite, in 10 of 10 tries at T = 2 for kernel 3 and at
T = 2-4 for kernel 5, in none at T = 1 or T >= kernel. Clips of T = 2 (the main job's) then skipped steps for a
non-finite gradient norm, and trained the adapters' temporal weights on a wrong gradient in the others. The
depthwise (decoder) form was right in those tries but gave a non-finite weight gradient in 14 of 484 pretraining
steps. The work is a few multiply-adds per element next to the attention's, so fp32 costs little.
"""

from __future__ import annotations

import torch
from torch import Tensor, nn


class TemporalConv(nn.Conv3d):
    """`channels -> channels`, kernel `(kernel, 1, 1)`, padding `kernel // 2` in time; `groups=channels` is the
    depthwise form. Parameters as `nn.Conv3d`'s (`weight (C, C / groups, k, 1, 1)`, `bias (C,)`); the output is
    fp32 whatever autocast is on."""

    def __init__(self, channels: int, kernel: int, groups: int = 1) -> None:
        super().__init__(channels, channels, (kernel, 1, 1), padding=(kernel // 2, 0, 0), groups=groups)

    def forward(self, x: Tensor) -> Tensor:
        """`x (B, C, T, H, W)` -> `(B, C, T, H, W)` fp32."""
        with torch.autocast(device_type=x.device.type, enabled=False):
            return super().forward(x.float())
