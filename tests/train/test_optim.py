"""The learning-rate schedule and the weight-decay groups against closed-form values, and the skipping of
non-finite steps."""

from __future__ import annotations

import math

import pytest
import torch
from torch import nn

from talon.config.schema import OptimConfig
from talon.train.optim import NonFiniteSteps, apply_gradients, build_optimizer, build_scheduler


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


class _CountedSGD(torch.optim.SGD):
    """SGD that counts its steps: a skipped step must not call it (SGD itself would pass over cleared grads)."""

    calls = 0

    def step(self, closure=None):  # noqa: ANN001, ANN201 (torch's signature)
        self.calls += 1
        return super().step(closure)


def _sgd_step(loss_scale: float, grad_clip: float | None) -> tuple[bool, torch.Tensor, nn.Parameter, int]:
    """One SGD step (lr 1) of the loss `loss_scale * (w . [3, 4])` from w = 0: its gradient is `loss_scale * [3, 4]`,
    norm `5 * |loss_scale|`. Returns whether it was applied, w after it, w, and the optimizer's step calls."""
    w = nn.Parameter(torch.zeros(2))
    model = nn.Module()
    model.w = w
    opt = _CountedSGD([w], lr=1.0)
    (loss_scale * (w * torch.tensor([3.0, 4.0])).sum()).backward()
    return apply_gradients(model, opt, grad_clip), w.detach().clone(), w, opt.calls


def test_a_finite_gradient_is_clipped_and_applied() -> None:
    applied, after, _, calls = _sgd_step(loss_scale=2.0, grad_clip=1.0)  # gradient [6, 8], norm 10, clipped to 1
    assert applied and calls == 1
    assert after.tolist() == pytest.approx([-0.6, -0.8], abs=1e-6)
    applied, after, _, _ = _sgd_step(loss_scale=2.0, grad_clip=None)  # no clipping
    assert applied and after.tolist() == pytest.approx([-6.0, -8.0], abs=1e-6)


@pytest.mark.parametrize("grad_clip", [1.0, None])
@pytest.mark.parametrize("scale", [math.nan, math.inf])
def test_a_non_finite_gradient_is_not_applied_and_is_cleared(scale: float, grad_clip: float | None) -> None:
    applied, after, w, calls = _sgd_step(loss_scale=scale, grad_clip=grad_clip)
    assert not applied
    assert calls == 0
    assert after.tolist() == [0.0, 0.0]
    assert w.grad is None


def test_non_finite_steps_in_a_row_stop_the_run_with_a_message() -> None:
    steps = NonFiniteSteps(limit=3)
    for outcome in (False, False, True, False, False):  # a step that is applied resets the run of skips
        steps.record(outcome, "epoch 0, step 1", "bf16")
    assert (steps.total, steps.in_a_row) == (4, 2)
    with pytest.raises(FloatingPointError, match=r"epoch 2, step 7: the gradient was not finite in 3 "
                                                 r"steps in a row \(5 skipped in all\) with precision bf16"):
        steps.record(False, "epoch 2, step 7", "bf16")
