"""Temporal heatmap decoder (paper section 3.4).

    tokens (B, T, P, D) -> Linear D->C_m -> (B*T, C_m, Hp, Wp) -> conv3x3 + GELU -> 2x up        (2 Hp)
    -> F + sigmoid(gamma) * TemporalRefine(F)    depthwise (k_t,1,1) Conv3d, pointwise Conv3d, gamma = gamma_init
    -> [2x up -> conv3x3 + GELU] x 2                                                            (8 Hp)
    -> 1x1 conv -> logits (B, T, K, 8 Hp, 8 Wp)
Upsampling is bilinear (no parameters). Temporal convolutions zero-pad at the clip ends so frames stay aligned.
The depthwise temporal convolution computes in fp32 even under bf16 autocast (`talon.model.temporal`).
Everything after the temporal refinement is per frame, so the last `tail` positions alone (a stream needs only its
window's last) are decoded exactly as in the whole clip's decode, and the up-stages, most of the decoder's work
(two 3 x 3 convolutions at 4 Hp and 8 Hp), run on those frames only.
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

from talon.config.schema import DecoderConfig
from talon.model.temporal import TemporalConv
from talon.model.tokens import fold_time, unfold_time


class TemporalRefine(nn.Module):
    """Depthwise `(k_t, 1, 1)` (in fp32, `TemporalConv`) then pointwise 3D convolution on `(B, C, T, H, W)`."""

    def __init__(self, channels: int, kernel: int) -> None:
        super().__init__()
        self.depthwise = TemporalConv(channels, kernel, groups=channels)
        self.pointwise = nn.Conv3d(channels, channels, 1)

    def forward(self, x: Tensor) -> Tensor:
        return self.pointwise(self.depthwise(x))


class GatedTemporalRefine(nn.Module):
    """`F + sigmoid(gamma) * TemporalRefine(F)` on per-frame maps `(B * T, C, H, W)`, gamma a scalar starting at
    `gamma_init`."""

    def __init__(self, channels: int, kernel: int, gamma_init: float = 0.0) -> None:
        super().__init__()
        self.refine = TemporalRefine(channels, kernel)
        self.gamma = nn.Parameter(torch.tensor(float(gamma_init)))

    def forward(self, x: Tensor, frames: int) -> Tensor:
        volume = unfold_time(x, frames).transpose(1, 2)  # (B, C, T, H, W)
        refined = fold_time(self.refine(volume).transpose(1, 2))  # (B * T, C, H, W)
        return x + torch.sigmoid(self.gamma) * refined


def _up_stage(channels: int) -> nn.Sequential:
    return nn.Sequential(nn.Upsample(scale_factor=2, mode="bilinear", align_corners=False),
                         nn.Conv2d(channels, channels, 3, padding=1), nn.GELU())


def decoded_positions(tail: int | None, frames: int) -> int:
    """How many of a `frames`-frame clip's last positions a decode with `tail` yields (all when None); a tail
    outside 1..frames is refused."""
    if tail is None:
        return frames
    if not 1 <= tail <= frames:
        raise ValueError(f"tail: {tail} positions of a {frames}-frame clip")
    return tail


class HeatmapDecoder(nn.Module):
    def __init__(self, dim: int, num_keypoints: int, cfg: DecoderConfig) -> None:
        super().__init__()
        c = cfg.channels
        self.proj = nn.Linear(dim, c)
        self.stem = nn.Sequential(nn.Conv2d(c, c, 3, padding=1), nn.GELU(),
                                  nn.Upsample(scale_factor=2, mode="bilinear", align_corners=False))
        self.temporal = GatedTemporalRefine(c, cfg.temporal_kernel, cfg.gamma_init)
        self.reach = cfg.temporal_kernel // 2  # frames on each side an output position reads
        self.up = nn.Sequential(_up_stage(c), _up_stage(c))
        self.head = nn.Conv2d(c, num_keypoints, 1)

    def forward(self, tokens: Tensor, grid: tuple[int, int], tail: int | None = None) -> Tensor:
        """`tokens (B, T, Hp * Wp, D)` patch tokens -> heatmap logits `(B, T', K, 8 Hp, 8 Wp)` of the last
        `T' = tail` positions (all `T` when None)."""
        frames = tokens.shape[1]
        kept = decoded_positions(tail, frames)
        x = fold_time(self.proj(tokens))  # (B * T, P, C_m)
        x = x.transpose(1, 2).unflatten(2, grid)  # (B * T, C_m, Hp, Wp)
        x = unfold_time(self.temporal(self.stem(x), frames), frames)[:, frames - kept:]  # (B, T', C_m, 2 Hp, 2 Wp)
        return unfold_time(self.head(self.up(fold_time(x))), kept)  # (B, T', K, 8 Hp, 8 Wp)
