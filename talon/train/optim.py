"""AdamW over the trainable parameters and the learning-rate schedule (paper, Implementation Details).

Schedule: a linear warm-up over `optim.warmup_epochs`, then a cosine that would reach 0 at `optim.epochs`,
built from torch's `LinearLR` and `CosineAnnealingLR` in a `SequentialLR`. `optim.lr_step: epoch` steps it once
per epoch (the first epoch at `lr / warmup`); `step` steps it every iteration, so the warm-up starts from
`lr / warmup_iterations`, near 0, and the cosine is smooth within epochs.

Weight decay: `optim.decay: matrices` (the default) exempts every parameter with fewer than two dimensions
(biases, norm scales, the adapters' `alpha` and the decoder's gate `gamma`) from decay, the usual practice for
AdamW on transformers: decaying `alpha` towards 0 would fight the adapters' learnt contribution. `all` decays
everything, as `AdamW(model.parameters())` does.
"""

from __future__ import annotations

import torch
from torch import nn
from torch.optim.lr_scheduler import CosineAnnealingLR, LinearLR, LRScheduler, SequentialLR

from talon.config import OptimConfig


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
