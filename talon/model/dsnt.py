"""Differentiable spatial-to-numerical transform (Nibali et al. 2018) and heatmap confidences.

Coordinates use the crop's DSNT normalisation with pixel centres: column `u` of a heatmap `W` wide sits at
`x = (2u + 1) / W - 1` (rows likewise). The softmax and the expectation always run in float32, also inside
an autocast region, so bf16 logits do not quantise the coordinates.
"""

from __future__ import annotations

import torch
from torch import Tensor

from talon.model.tokens import normalized_centres


def dsnt(logits: Tensor) -> tuple[Tensor, Tensor]:
    """`logits (..., H, W)` -> probabilities `(..., H, W)` (float32, each map sums to 1) and expected
    coordinates `(..., 2)` as `(x, y)` in [-1, 1]."""
    with torch.autocast(device_type=logits.device.type, enabled=False):
        height, width = logits.shape[-2:]
        probs = torch.softmax(logits.float().flatten(-2), dim=-1).unflatten(-1, (height, width))
        xs = normalized_centres(width, logits.device)
        ys = normalized_centres(height, logits.device)
        x = (probs.sum(dim=-2) * xs).sum(dim=-1)  # marginal over rows, then E[x]
        y = (probs.sum(dim=-1) * ys).sum(dim=-1)
        return probs, torch.stack([x, y], dim=-1)


def mass_near(probs: Tensor, coords: Tensor, radius_px: float = 3.0) -> Tensor:
    """Confidence of each map: the probability mass within `radius_px` heatmap pixels of `coords`.

    probs `(..., H, W)`, coords `(..., 2)` normalised `(x, y)` -> `(...,)` in [0, 1].
    """
    with torch.no_grad(), torch.autocast(device_type=probs.device.type, enabled=False):
        height, width = probs.shape[-2:]
        # Offsets in heatmap pixels: a normalised step of 2 / W is one pixel.
        dx = (normalized_centres(width, probs.device) - coords[..., 0:1].float()) * (width / 2.0)  # (..., W)
        dy = (normalized_centres(height, probs.device) - coords[..., 1:2].float()) * (height / 2.0)  # (..., H)
        inside = (dy[..., :, None] ** 2 + dx[..., None, :] ** 2) <= radius_px**2  # (..., H, W)
        return (probs.float() * inside).sum(dim=(-2, -1))
