"""Differentiable spatial-to-numerical transform (Nibali et al. 2018), the read-out of keypoints, and confidences.

Coordinates use the crop's DSNT normalisation with pixel centres: column `u` of a heatmap `W` wide sits at
`x = (2u + 1) / W - 1` (rows likewise). The softmax and the expectation always run in float32, also inside
an autocast region, so bf16 logits do not quantise the coordinates.

Training always reads a map by its DSNT expectation (the paper's, differentiable). A map that is not yet sure
which of two places holds its keypoint (two bus corners that look alike) puts mass on both, and its expectation
lies between them, nearer the crop centre than either; `peak_expectation` reads such a map by its most
probable place instead (`model.decoder.readout`).
"""

from __future__ import annotations

import torch
from torch import Tensor

from talon.model.tokens import normalized_centres


def _expectation(probs: Tensor) -> Tensor:
    """Float32 maps `(..., H, W)` that each sum to 1 -> their expected `(x, y)` `(..., 2)` in [-1, 1]."""
    height, width = probs.shape[-2:]
    x = (probs.sum(dim=-2) * normalized_centres(width, probs.device)).sum(dim=-1)  # marginal over rows, then E[x]
    y = (probs.sum(dim=-1) * normalized_centres(height, probs.device)).sum(dim=-1)
    return torch.stack([x, y], dim=-1)


def dsnt(logits: Tensor) -> tuple[Tensor, Tensor]:
    """`logits (..., H, W)` -> probabilities `(..., H, W)` (float32, each map sums to 1) and expected
    coordinates `(..., 2)` as `(x, y)` in [-1, 1]."""
    with torch.autocast(device_type=logits.device.type, enabled=False):
        height, width = logits.shape[-2:]
        probs = torch.softmax(logits.float().flatten(-2), dim=-1).unflatten(-1, (height, width))
        return probs, _expectation(probs)


RADIUS_PX = 3.0  # heatmap pixels: the disc of a map's confidence and of its peak read-out


def _disc(height: int, width: int, coords: Tensor, radius_px: float) -> Tensor:
    """`(..., H, W)` bool: the heatmap pixels whose centres lie within `radius_px` of `coords (..., 2)`."""
    # Offsets in heatmap pixels: a normalised step of 2 / W is one pixel.
    dx = (normalized_centres(width, coords.device) - coords[..., 0:1].float()) * (width / 2.0)  # (..., W)
    dy = (normalized_centres(height, coords.device) - coords[..., 1:2].float()) * (height / 2.0)  # (..., H)
    return (dy[..., :, None] ** 2 + dx[..., None, :] ** 2) <= radius_px**2


def mass_near(probs: Tensor, coords: Tensor, radius_px: float = RADIUS_PX) -> Tensor:
    """Confidence of each map: the probability mass within `radius_px` heatmap pixels of `coords`.

    probs `(..., H, W)`, coords `(..., 2)` normalised `(x, y)` -> `(...,)` in [0, 1].
    """
    with torch.no_grad(), torch.autocast(device_type=probs.device.type, enabled=False):
        inside = _disc(*probs.shape[-2:], coords, radius_px)  # (..., H, W)
        return (probs.float() * inside).sum(dim=(-2, -1))


def peak_expectation(probs: Tensor, radius_px: float = RADIUS_PX) -> Tensor:
    """Each map's mode, refined: the expected `(x, y)` over the disc of `radius_px` heatmap pixels around its most
    probable pixel, the disc's probabilities renormalised. probs `(..., H, W)` -> `(..., 2)` normalised, float32.
    A map with one mode reads as its expectation does; one with several reads as the mode that holds its most
    probable pixel (ties: the first in row-major order), so `mass_near` at the result is that mode's mass.
    No gradient."""
    with torch.no_grad(), torch.autocast(device_type=probs.device.type, enabled=False):
        height, width = probs.shape[-2:]
        p = probs.float()
        best = p.flatten(-2).argmax(dim=-1)  # (...,) row-major pixel index
        mode = torch.stack([normalized_centres(width, p.device)[best % width],
                            normalized_centres(height, p.device)[torch.div(best, width, rounding_mode="floor")]], -1)
        near = p * _disc(height, width, mode, radius_px)  # (..., H, W)
        return _expectation(near / near.sum(dim=(-2, -1), keepdim=True))  # the mode's pixel keeps the sum > 0
