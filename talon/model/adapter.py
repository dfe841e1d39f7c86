"""Spatiotemporal adapter (paper eq. 2-3) and where it is wired into a frozen block.

    Y = W_in x                      (B*T, P, D) -> (B, C, T, Hp, Wp)
    Z = GELU(Conv3d_1x3x3(Y) + Conv3d_3x1x1(Y))
    x_hat = x + alpha * W_out Dropout(Z)        patch tokens only; prefix tokens pass unchanged

`WIRING` maps a placement name to the `Block` slot the adapter fills (`pre_mhsa`: between `norm1` and
attention, the paper; `post_mhsa`: on the attention output before the residual add). `none` has no entry:
the frozen baseline builds no adapters at all.
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

from talon.config.schema import AdapterConfig, BackboneConfig
from talon.model.temporal import TemporalConv
from talon.model.tokens import TokenGrid, fold_time, unfold_time

WIRING: dict[str, str | None] = {"pre_mhsa": "pre_attn", "post_mhsa": "post_attn", "none": None}


class SpatioTemporalAdapter(nn.Module):
    """Factorised 3D-convolution bottleneck on the patch tokens of a `(B * T, n_prefix + P, D)` tensor."""

    def __init__(self, dim: int, bottleneck: int, temporal_kernel: int = 3, dropout: float = 0.1,
                 alpha_init: float = 1e-3) -> None:
        super().__init__()
        self.w_in = nn.Linear(dim, bottleneck)
        self.spatial = nn.Conv3d(bottleneck, bottleneck, (1, 3, 3), padding=(0, 1, 1))
        self.temporal = TemporalConv(bottleneck, temporal_kernel)  # in fp32 under autocast (talon.model.temporal)
        self.act = nn.GELU()
        self.drop = nn.Dropout(dropout)
        self.w_out = nn.Linear(bottleneck, dim)
        self.alpha = nn.Parameter(torch.tensor(float(alpha_init)))

    def forward(self, x: Tensor, grid: TokenGrid) -> Tensor:
        """`x (B * T, n_prefix + P, D)` -> same shape; only the `P` patch tokens change."""
        prefix, patches = x[:, : grid.n_prefix], x[:, grid.n_prefix :]
        y = unfold_time(self.w_in(patches), grid.frames)  # (B, T, P, C)
        y = y.unflatten(2, (grid.height, grid.width)).permute(0, 4, 1, 2, 3)  # (B, C, T, Hp, Wp)
        z = self.act(self.spatial(y) + self.temporal(y))
        z = fold_time(z.permute(0, 2, 3, 4, 1)).flatten(1, 2)  # (B * T, P, C)
        patches = patches + self.alpha * self.w_out(self.drop(z))
        return torch.cat([prefix.to(patches.dtype), patches], dim=1)


def adapted_blocks(backbone_cfg: BackboneConfig, cfg: AdapterConfig) -> list[int]:
    """Indices of the blocks that get an adapter: the last `depth` (`ModelConfig` keeps it within the
    backbone's depth); none for placement `none`."""
    if WIRING[cfg.placement] is None:
        return []
    return list(range(backbone_cfg.depth - cfg.depth, backbone_cfg.depth))


def build_adapters(backbone_cfg: BackboneConfig, cfg: AdapterConfig) -> nn.ModuleList:
    """One adapter per adapted block, in block order."""
    return nn.ModuleList(
        SpatioTemporalAdapter(backbone_cfg.embed_dim, cfg.bottleneck, cfg.temporal_kernel, cfg.dropout,
                              cfg.alpha_init)
        for _ in adapted_blocks(backbone_cfg, cfg))
