"""One optimiser step on a clip batch, without Ray: what every Train worker's loop runs
(`talon.train.loop`), and the in-process benchmarks and the GPU pretraining (`research/gpu_pretrain.py`) too."""

from __future__ import annotations

import numpy as np
import torch

from talon.config.schema import TalonConfig
from talon.model.losses import LossTerms, talon_loss
from talon.model.precision import autocast
from talon.model.talon import TalonModel
from talon.train.batch import dense_labels, to_tensors
from talon.train.optim import apply_gradients


def optimizer_step(model: TalonModel, ddp: torch.nn.Module, optimizer: torch.optim.Optimizer,
                   batch: dict[str, np.ndarray], cfg: TalonConfig, lam_tok: float, symmetries: torch.Tensor | None,
                   precision: str, device: torch.device) -> tuple[LossTerms, bool]:
    """One training step on a clip batch (`talon.data.clips`, numpy `(B, T, ...)`): forward through `ddp` (the
    DDP wrapper, or `model` itself on one rank), the loss at token weight `lam_tok`, backward, and the optimiser's
    update unless a gradient is non-finite. Returns the loss terms and whether the update was applied."""
    clip, keypoints, visibility = to_tensors(batch, device)
    with autocast(precision, device):
        out = ddp(clip)
    terms = talon_loss(out, keypoints, visibility, cfg.loss, lam_tok, symmetries,
                       dense_labels(batch, device, cfg.loss.dense_frame))
    optimizer.zero_grad(set_to_none=True)
    terms.total.backward()
    return terms, apply_gradients(model, optimizer, cfg.optim.grad_clip)
