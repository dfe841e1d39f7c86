"""The torch backend of the pose pipeline: a trained `TalonModel` in eval mode on a device and a precision."""

from __future__ import annotations

from typing import cast

import numpy as np
import torch

from talon.inference.network import ModelOutput, Tokens, join_tokens
from talon.model.precision import autocast, resolve_precision
from talon.model.talon import TalonModel, TalonOutput


class TorchNetwork:
    """The trained `TalonModel` in eval mode on `device` (the CPU unless told otherwise), in `precision`
    (`optim.precision` resolved for that device: `auto` is bf16 autocast on a GPU that has it). Inputs go to
    the device and outputs come back to the host as float32."""

    backend = "torch"

    def __init__(self, model: torch.nn.Module, precision: str, device: torch.device | str = "cpu") -> None:
        self.device = torch.device(device)
        self.model = model.to(self.device).eval()
        self.precision = resolve_precision(precision, self.device)
        self.splits = isinstance(model, TalonModel)  # tests stand other modules in for the network

    @staticmethod
    def _output(out: TalonOutput) -> ModelOutput:
        return ModelOutput(coords=out.keypoints.float().cpu().numpy(), confidence=out.confidence.float().cpu().numpy())

    def _input(self, x: np.ndarray) -> torch.Tensor:
        return torch.from_numpy(x).to(self.device, non_blocking=True)

    @torch.no_grad()
    def __call__(self, x: np.ndarray) -> ModelOutput:
        with autocast(self.precision, self.device):
            return self._output(self.model(self._input(x)))

    @torch.no_grad()
    def prefix(self, x: np.ndarray) -> torch.Tensor:
        with autocast(self.precision, self.device):
            return cast(TalonModel, self.model).prefix(self._input(x))

    @torch.no_grad()
    def suffix(self, tokens: Tokens) -> ModelOutput:
        with autocast(self.precision, self.device):
            return self._output(cast(TalonModel, self.model).suffix(join_tokens(tokens), tail=1))
