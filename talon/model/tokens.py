"""Token layout shared by the backbone, adapters, decoder and token loss.

The backbone sees frames as a batch of `N = B * T` images, each a sequence of `n_prefix` prefix tokens
(1 CLS + registers) followed by `P = Hp * Wp` patch tokens in row-major order. Folding and unfolding the
`(B, T)` axes happens only through `fold_time` / `unfold_time` here.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor


@dataclass(frozen=True)
class TokenGrid:
    """How a `(B * T, n_prefix + Hp * Wp, D)` token tensor is laid out."""

    frames: int
    height: int
    width: int
    n_prefix: int

    @property
    def num_patches(self) -> int:
        return self.height * self.width


def fold_time(x: Tensor) -> Tensor:
    """`(B, T, ...)` -> `(B * T, ...)`."""
    return x.flatten(0, 1)


def unfold_time(x: Tensor, frames: int) -> Tensor:
    """`(B * T, ...)` -> `(B, T, ...)`; raises if the leading size is not a multiple of `frames`."""
    if x.shape[0] % frames:
        raise ValueError(f"unfold_time: leading size {x.shape[0]} is not a multiple of T={frames}")
    return x.unflatten(0, (x.shape[0] // frames, frames))


def normalized_centres(size: int, device: torch.device | None = None) -> Tensor:
    """DSNT coordinates of the `size` pixel (or patch) centres along one axis: `c = (2u + 1) / size - 1`."""
    return (2.0 * torch.arange(size, dtype=torch.float32, device=device) + 1.0) / size - 1.0


def patch_centres(height: int, width: int, device: torch.device | None = None) -> Tensor:
    """`(Hp * Wp, 2)` patch centres as `(x, y)` in the crop's [-1, 1] DSNT normalisation, row-major.

    A patch of `s` pixels at column `j` has its centre at crop pixel `s j + (s - 1) / 2`, whose normalised
    coordinate is `(2 j + 1) / Wp - 1` for any `s`: the same formula at patch resolution.
    """
    ys = normalized_centres(height, device)
    xs = normalized_centres(width, device)
    gy, gx = torch.meshgrid(ys, xs, indexing="ij")
    return torch.stack([gx, gy], dim=-1).reshape(-1, 2)
