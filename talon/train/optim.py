"""AdamW over the trainable parameters and the learning-rate schedule (paper, Implementation Details).

Schedule: a linear warm-up over `optim.warmup_epochs`, then a cosine that would reach 0 at `optim.epochs`,
built from torch's `LinearLR` and `CosineAnnealingLR` in a `SequentialLR`. `optim.lr_step: epoch` steps it once
per epoch (the first epoch at `lr / warmup`); `step` steps it every iteration, so the warm-up starts from
`lr / warmup_iterations`, near 0, and the cosine is smooth within epochs.

Weight decay: `optim.decay: matrices` (the default) exempts every parameter with fewer than two dimensions
(biases, norm scales, the adapters' `alpha` and the decoder's gate `gamma`) from decay, the usual practice for
AdamW on transformers: decaying `alpha` towards 0 would fight the adapters' learnt contribution. `all` decays
everything, as `AdamW(model.parameters())` does.

Non-finite steps: a batch whose gradient is not finite (a NaN or an inf anywhere, as a non-finite loss gives)
is not applied (`apply_gradients`); `NonFiniteSteps` counts them and stops the run with a message once `limit`
come in a row: then the run itself diverges (a learning rate or a precision). The error is a worker failure,
so Ray Train's `max_failures` retries resume from the last checkpoint before the run fails.
"""

from __future__ import annotations

import math

import torch
from torch import nn
from torch.optim.lr_scheduler import CosineAnnealingLR, LinearLR, LRScheduler, SequentialLR

from talon.config.schema import OptimConfig


def build_optimizer(model: nn.Module, cfg: OptimConfig) -> torch.optim.AdamW:
    """AdamW over `model`'s trainable parameters: one group, or a decayed and an undecayed group."""
    params = [p for p in model.parameters() if p.requires_grad]
    if cfg.decay == "all":
        return torch.optim.AdamW(params, lr=cfg.lr, weight_decay=cfg.weight_decay)
    groups = [{"params": [p for p in params if p.ndim >= 2], "weight_decay": cfg.weight_decay},
              {"params": [p for p in params if p.ndim < 2], "weight_decay": 0.0}]
    return torch.optim.AdamW([g for g in groups if g["params"]], lr=cfg.lr)


def build_scheduler(optimizer: torch.optim.Optimizer, cfg: OptimConfig, steps_per_epoch: int) -> LRScheduler:
    """The warm-up + cosine schedule in units of epochs or iterations (`cfg.lr_step`); call `step()` once per
    unit. `steps_per_epoch` is this rank's optimizer steps per epoch."""
    per = steps_per_epoch if cfg.lr_step == "step" else 1
    warmup, total = cfg.warmup_epochs * per, cfg.epochs * per
    cosine = CosineAnnealingLR(optimizer, T_max=max(1, total - warmup), eta_min=0.0)
    if warmup <= 1:
        return cosine
    ramp = LinearLR(optimizer, start_factor=1.0 / warmup, end_factor=1.0, total_iters=warmup - 1)
    return SequentialLR(optimizer, [ramp, cosine], milestones=[warmup])


def apply_gradients(model: nn.Module, optimizer: torch.optim.Optimizer, grad_clip: float | None) -> bool:
    """Clip the gradients of the last backward pass to norm `grad_clip` (None: no clipping) and take the optimizer
    step, unless their total norm is not finite: then the step is skipped and the gradients cleared. Under DDP
    the gradients are all-reduced before this, so every rank takes the same decision. Returns whether the step
    was taken."""
    params = [p for p in model.parameters() if p.grad is not None]
    norm = torch.nn.utils.clip_grad_norm_(params, grad_clip or math.inf)
    if not torch.isfinite(norm):
        optimizer.zero_grad(set_to_none=True)
        return False
    optimizer.step()
    return True


class NonFiniteSteps:
    """Counts the training steps skipped for a non-finite gradient; `limit` in a row is an error."""

    def __init__(self, limit: int) -> None:
        if limit < 1:
            raise ValueError(f"limit: {limit} must be >= 1")
        self.limit = limit
        self.total = 0
        self.in_a_row = 0

    def record(self, applied: bool, where: str, precision: str) -> None:
        """Note one step's outcome (`where`: the epoch and step, for the message); raises `FloatingPointError`
        at the `limit`-th skipped step in a row."""
        if applied:
            self.in_a_row = 0
            return
        self.total += 1
        self.in_a_row += 1
        if self.in_a_row >= self.limit:
            raise FloatingPointError(
                f"{where}: the gradient was not finite in {self.in_a_row} steps in a row ({self.total} "
                f"skipped in all) with precision {precision}: the run diverges; lower optim.lr, or set "
                f"optim.precision=fp32")
