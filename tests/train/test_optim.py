"""The learning-rate schedule and the weight-decay groups against closed-form values."""

from __future__ import annotations

import math

import pytest
import torch
from torch import nn

from talon.config import OptimConfig
from talon.train.optim import build_optimizer, build_scheduler


def _lrs(cfg: OptimConfig, steps_per_epoch: int, units: int) -> list[float]:
    opt = torch.optim.AdamW([nn.Parameter(torch.zeros(2, 2))], lr=cfg.lr)
    sched = build_scheduler(opt, cfg, steps_per_epoch)
    out = []
    for _ in range(units):
        out.append(opt.param_groups[0]["lr"])
        opt.step()
        sched.step()
    return out


def test_epoch_schedule_is_linear_warmup_then_cosine() -> None:
    cfg = OptimConfig(lr=1.0, warmup_epochs=4, epochs=12, lr_step="epoch")
    expected = [(e + 1) / 4 for e in range(4)] + [0.5 * (1 + math.cos(math.pi * (e - 4) / 8)) for e in range(4, 12)]
    assert _lrs(cfg, steps_per_epoch=7, units=12) == pytest.approx(expected, abs=1e-12)


def test_step_schedule_warms_up_from_near_zero_per_iteration() -> None:
    cfg = OptimConfig(lr=2.0, warmup_epochs=2, epochs=5, lr_step="step")
    lrs = _lrs(cfg, steps_per_epoch=10, units=50)
    assert lrs[:20] == pytest.approx([2.0 * (i + 1) / 20 for i in range(20)], abs=1e-12)
    assert lrs[20:] == pytest.approx([1.0 * (1 + math.cos(math.pi * (i - 20) / 30)) for i in range(20, 50)], abs=1e-12)


def test_no_warmup_starts_at_the_base_rate() -> None:
    assert _lrs(OptimConfig(lr=1.0, warmup_epochs=0, epochs=4, lr_step="epoch"), 1, 1) == [1.0]


class _Tiny(nn.Module):
    def __init__(self) -> None:
        super().__init__()
        self.linear = nn.Linear(3, 3)
        self.norm = nn.LayerNorm(3)
        self.alpha = nn.Parameter(torch.tensor(1e-3))
        self.frozen = nn.Parameter(torch.ones(3, 3), requires_grad=False)


def test_decay_groups_exempt_vectors_and_scalars() -> None:
    model = _Tiny()
    groups = build_optimizer(model, OptimConfig(weight_decay=0.05, decay="matrices")).param_groups
    decayed = {id(p) for g in groups if g["weight_decay"] > 0 for p in g["params"]}
    undecayed = {id(p) for g in groups if g["weight_decay"] == 0 for p in g["params"]}
    assert decayed == {id(model.linear.weight)}
    assert undecayed == {id(model.linear.bias), id(model.norm.weight), id(model.norm.bias), id(model.alpha)}
    (single,) = build_optimizer(model, OptimConfig(weight_decay=0.05, decay="all")).param_groups
    assert single["weight_decay"] == 0.05 and len(single["params"]) == 5
