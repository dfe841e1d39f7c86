"""The dense-label objective (`model.dense_head`, `talon.data.dense`): each patch token predicts the dense vector
(a surface normal or object coordinates, `loss.dense_kind`) and the spacecraft coverage of the `SUB x SUB` cells
of its patch.

The head is one linear map per token, on purpose: whatever the targets ask for has to be in the backbone's
tokens, where the frozen TALON model finds it later; a deep head would learn it instead and be thrown away.

    tokens (B, T, Hp * Wp, D) -> Linear D -> 4 SUB^2 -> (B, T, 4, SUB Hp, SUB Wp)
    channels 0-2: the vector (a normal of any length, its direction compared; coordinates as they are),
    channel 3: the coverage logit
"""

from __future__ import annotations

import torch.nn.functional as F
from torch import Tensor, nn

from talon.data.dense import CHANNELS, FULL, HALF_RANGE, MID

SUB = 4  # cells per patch side: 4 x 4 cells of 4 x 4 pixels for patch 16
COVERED = 0.5  # cells at least this much spacecraft count in the vector term


class DenseHead(nn.Module):
    """One linear map from a patch token to the normal and coverage logit of its `SUB x SUB` cells."""

    def __init__(self, dim: int) -> None:
        super().__init__()
        self.proj = nn.Linear(dim, CHANNELS * SUB * SUB)

    def forward(self, tokens: Tensor, grid: tuple[int, int]) -> Tensor:
        """`tokens (B, T, Hp * Wp, D)` -> `(B, T, 4, SUB Hp, SUB Wp)`."""
        b, t = tokens.shape[:2]
        hp, wp = grid
        x = self.proj(tokens).float().view(b, t, hp, wp, CHANNELS, SUB, SUB)
        return x.permute(0, 1, 4, 2, 5, 3, 6).reshape(b, t, CHANNELS, hp * SUB, wp * SUB)


def dense_targets(encoded: Tensor, size: tuple[int, int]) -> tuple[Tensor, Tensor]:
    """Encoded dense labels `(B, T, S, S, 4)` uint8 -> per cell `coverage * v (B, T, 3, h, w)` and coverage
    `(B, T, h, w)`, averaged over each cell (the encoding is linear, `talon.data.dense`); `size = (h, w)`."""
    b, t = encoded.shape[:2]
    x = encoded.float().flatten(0, 1).permute(0, 3, 1, 2)  # (B * T, 4, S, S)
    x = F.adaptive_avg_pool2d(x, size).unflatten(0, (b, t))
    return (x[:, :, :3] - MID) / HALF_RANGE, x[:, :, 3] / FULL


def _normal_error(pred: Tensor, scaled: Tensor, coverage: Tensor) -> Tensor:
    """`1 - cos` between predicted and labelled normals (`scaled = coverage * n`: its direction is the normal's)."""
    return 1.0 - F.cosine_similarity(pred, scaled, dim=2, eps=1e-6)


def _coord_error(pred: Tensor, scaled: Tensor, coverage: Tensor) -> Tensor:
    """The L1 distance, summed over the 3 axes, between predicted coordinates and the cell's coverage-weighted
    mean (`scaled / coverage`; the clamp only touches cells the mask leaves out)."""
    return (pred - scaled / coverage.clamp_min(COVERED)[:, :, None]).abs().sum(2)


VECTOR_ERRORS = {"normals": _normal_error, "coords": _coord_error}  # keyed by talon.config.schema.DENSE_KINDS


def dense_loss(pred: Tensor, encoded: Tensor, frames: Tensor, kind: str) -> Tensor:
    """Coverage BCE over every cell plus, over the covered cells (`coverage >= COVERED`), the vector term of
    `kind` (`VECTOR_ERRORS`), each averaged over the frames `frames (B, T)` bool marks; `pred` as `DenseHead`
    returns it, `encoded (B, T, S, S, 4)` uint8."""
    scaled, coverage = dense_targets(encoded, pred.shape[-2:])  # coverage * v (B, T, 3, h, w), (B, T, h, w)
    weight = frames.float()[..., None, None].expand_as(coverage)  # (B, T, h, w)
    bce = F.binary_cross_entropy_with_logits(pred[:, :, 3], coverage, reduction="none")
    bce = (bce * weight).sum() / weight.sum().clamp_min(1.0)
    covered = weight * (coverage >= COVERED).float()
    error = VECTOR_ERRORS[kind](pred[:, :, :3], scaled, coverage)  # (B, T, h, w)
    return bce + (error * covered).sum() / covered.sum().clamp_min(1.0)
