"""The backend contract of the pose pipeline: `Network(x)` on float32 clips `(N, T, 3, S, S)` in [0, 1] gives a
`ModelOutput`. `talon.inference.torch_backend.TorchNetwork` and `talon.inference.onnx_backend.OnnxNetwork` are the
two backends; a `SplitNetwork` also runs the model in its two parts for a stream's per-frame cache.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Protocol

import numpy as np
import torch

Tokens = torch.Tensor | Sequence[torch.Tensor]  # a window's tokens `(N, T, L, D)`, or its T frames' `(N, 1, L, D)`


@dataclass(frozen=True)
class ModelOutput:
    """`coords (N, T, K, 2)` DSNT-normalised crop coordinates and `confidence (N, T, K)`, float32 (one position,
    not `T`, from `SplitNetwork.suffix`)."""

    coords: np.ndarray
    confidence: np.ndarray


def join_tokens(tokens: Tokens) -> torch.Tensor:
    """A window's tokens `(N, T, L, D)`: as given, or its frames' joined in order along T. A stream's session
    hands over its cached frames unjoined, so that the network's own thread does the join
    (`talon.serve.shared_network`: every torch operation of a replica on one thread)."""
    return tokens if isinstance(tokens, torch.Tensor) else torch.cat(list(tokens), dim=1)


class Network(Protocol):
    """A backend: `backend` (one of `talon.inference.BACKENDS`), the `precision` it computes in, whether it
    `splits` (is a `SplitNetwork`), and the call itself."""

    backend: str
    precision: str
    splits: bool

    def __call__(self, x: np.ndarray) -> ModelOutput:
        """`x (N, T, 3, S, S)` float32 RGB in [0, 1] -> normalised keypoints and confidences."""


class SplitNetwork(Network, Protocol):
    """A backend whose `splits` is true: it also runs the model in its two parts (`TalonModel.prefix` /
    `suffix`, split at the first adapted block), so a stream computes each frame's prefix once and decodes only its
    window's last position (`talon.inference.online`)."""

    def prefix(self, x: np.ndarray) -> torch.Tensor:
        """`x (N, T, 3, S, S)` float32 in [0, 1] -> tokens `(N, T, L, D)` entering the first adapted block."""

    def suffix(self, tokens: Tokens) -> ModelOutput:
        """Tokens `(N, T, L, D)` (or their T frames, `join_tokens`) -> normalised keypoints `(N, 1, K, 2)` and
        confidences `(N, 1, K)` of each window's last position, the only one decoded (`TalonModel.suffix(tail=1)`)."""
