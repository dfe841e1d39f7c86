"""The paper-fidelity switches and the full fine-tune baseline, each on a case whose answer is known in closed
form (issue: training that visibly learns pose, item 5)."""

from __future__ import annotations

import math

import pytest
import torch
import torch.nn.functional as F

from talon.config.schema import DecoderConfig, LossConfig, TokenLossConfig
from talon.model import build_model
from talon.model.decoder import HeatmapDecoder
from talon.model.losses import (
    adapter_token_loss,
    alignment_loss,
    smoothness_loss,
    talon_loss,
    token_loss,
    token_prior,
)
from talon.model.summary import parameter_table


def _quadratic_tracks(accel: float, frames: int = 5) -> torch.Tensor:
    """Keypoints (1, T, 1, 2) moving as x = y = accel / 2 t^2: second difference `accel` per axis."""
    t = torch.arange(frames, dtype=torch.float32)
    xy = 0.5 * accel * t**2
    return torch.stack([xy, xy], -1)[None, :, None, :]


def test_smoothness_on_the_error_leaves_true_motion_unpenalised() -> None:
    truth = _quadratic_tracks(0.02)
    visible = torch.ones(1, 5, 1, dtype=torch.bool)
    # A perfect prediction of an accelerating keypoint: 2 (x, y) * 0.02^2 on the raw prediction, 0 on the error.
    assert float(smoothness_loss(truth, visible)) == pytest.approx(2 * 0.02**2, rel=1e-5)
    assert float(smoothness_loss(truth, visible, truth)) == 0.0
    # A prediction off by a constant stays at 0 on the error; a wobble of +-e is penalised on both.
    assert float(smoothness_loss(truth + 0.1, visible, truth)) == pytest.approx(0.0, abs=1e-10)
    wobble = torch.tensor([0.0, 0.01, 0.0, 0.01, 0.0]).view(1, 5, 1, 1).expand(1, 5, 1, 2)
    assert float(smoothness_loss(truth + wobble, visible, truth)) == pytest.approx(2 * 0.02**2, rel=1e-4)


def test_talon_loss_uses_the_configured_smoothness_target(make_cfg) -> None:
    model = build_model(make_cfg("none"), 1)
    out = model(torch.rand(1, 5, 3, 32, 32))
    out.coords = _quadratic_tracks(0.02)
    visible = torch.ones(1, 5, 1, dtype=torch.bool)
    on_error = talon_loss(out, out.coords, visible, LossConfig(smooth_on="error"), 0.0)
    on_prediction = talon_loss(out, out.coords, visible, LossConfig(smooth_on="prediction"), 0.0)
    assert float(on_error.smooth) == 0.0
    assert float(on_prediction.smooth) == pytest.approx(2 * 0.02**2, rel=1e-5)


@pytest.mark.parametrize("alpha", [1e-3, 0.05])
def test_gate_can_start_mirroring_alpha(alpha: float) -> None:
    logit = math.log(alpha / (1 - alpha))
    decoder = HeatmapDecoder(16, 3, DecoderConfig(channels=8, gamma_init=logit))
    assert float(torch.sigmoid(decoder.temporal.gamma.detach())) == pytest.approx(alpha, rel=1e-6)
    assert float(torch.sigmoid(HeatmapDecoder(16, 3, DecoderConfig(channels=8)).temporal.gamma.detach())) == 0.5
    # The gated block is F + alpha * refine(F): exactly that on a random input.
    x = torch.randn(2 * 3, 8, 4, 4)
    refined = decoder.temporal.refine(x.unflatten(0, (2, 3)).transpose(1, 2)).transpose(1, 2).flatten(0, 1)
    assert torch.allclose(decoder.temporal(x, 3), x + alpha * refined, atol=1e-6)


def _token_case() -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    g = torch.Generator().manual_seed(3)
    tokens = torch.randn(1, 2, 16, 8, generator=g, requires_grad=True)  # (B, T, P = 4 x 4, D)
    keypoints = torch.rand(1, 2, 3, 2, generator=g) * 1.4 - 0.7
    return tokens, keypoints, torch.ones(1, 2, 3, dtype=torch.bool)


def test_detached_prototype_gives_the_gradient_of_a_fixed_target() -> None:
    tokens, keypoints, visible = _token_case()
    detached = TokenLossConfig(detach_prototype=True)
    (grad_detached,) = torch.autograd.grad(token_loss(tokens, keypoints, visible, (4, 4), detached).align, tokens)
    (grad_free,) = torch.autograd.grad(token_loss(tokens, keypoints, visible, (4, 4), TokenLossConfig()).align,
                                       tokens)
    # Independent derivation: the prototype computed from a constant copy of the tokens is a fixed target.
    log_q = token_prior(keypoints.flatten(0, 1), (4, 4), 0.35)
    f_bar = F.normalize(tokens.flatten(0, 1), dim=-1)
    mu = F.normalize(log_q.exp() @ F.normalize(tokens.detach().flatten(0, 1), dim=-1), dim=-1)
    log_q_hat = torch.log_softmax(mu @ f_bar.transpose(1, 2) / 0.1, dim=-1)
    (expected,) = torch.autograd.grad(alignment_loss(log_q, log_q_hat, visible.flatten(0, 1)), tokens)
    assert torch.allclose(grad_detached, expected, atol=1e-6)
    assert not torch.allclose(grad_free, expected, atol=1e-4)


def test_token_loss_source_last_or_mean_of_all_adapters(make_cfg) -> None:
    model = build_model(make_cfg("pre_mhsa", 3), 3)
    out = model(torch.rand(1, 2, 3, 64, 64))
    _, keypoints, visible = _token_case()
    each = [float(token_loss(t, keypoints, visible, out.grid, TokenLossConfig()).total) for t in out.adapter_tokens]
    assert len(each) == 3 and len(set(each)) == 3
    last = float(adapter_token_loss(out, keypoints, visible, TokenLossConfig(source="last")))
    mean = float(adapter_token_loss(out, keypoints, visible, TokenLossConfig(source="mean")))
    assert last == pytest.approx(each[-1], rel=1e-6)
    assert mean == pytest.approx(sum(each) / 3, rel=1e-6)


def test_full_fine_tune_gives_every_backbone_parameter_a_gradient(make_cfg) -> None:
    cfg = make_cfg("none")
    cfg = cfg.model_copy(update={"backbone": cfg.backbone.model_copy(update={"trainable": True})})
    model = build_model(cfg, 4).train()
    assert model.backbone.training
    out = model(torch.rand(2, 2, 3, 32, 32))
    talon_loss(out, torch.rand(2, 2, 4, 2) - 0.5, torch.ones(2, 2, 4, dtype=torch.bool), LossConfig(), 0.0
               ).total.backward()
    frozen = [n for n, p in model.backbone.named_parameters() if not p.requires_grad]
    assert frozen == ["mask_token"]  # used only by DINOv3's masked-image pretraining, never in a forward here
    missing = [n for n, p in model.backbone.named_parameters()
               if p.requires_grad and (p.grad is None or not torch.any(p.grad != 0))]
    assert not missing, f"no gradient for {missing}"
    state = model.trainable_state_dict()
    assert {f"backbone.{k}" for k in model.backbone.state_dict()} <= set(state)
    rows = {r["part"]: r for r in parameter_table(cfg, 4)}
    n_backbone = sum(p.numel() for p in model.backbone.parameters())
    n_mask = model.backbone.mask_token.numel()
    assert rows["backbone"]["trainable"] == n_backbone - n_mask and rows["backbone"]["frozen"] == n_mask
