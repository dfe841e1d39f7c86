"""Losses against closed-form values: token alignment (eq. 4-8), keypoint, heatmap, smoothness, schedule."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
import torch

from talon.config.schema import TokenLossConfig
from talon.model.losses import (
    diversity_loss,
    gaussian_heatmaps,
    heatmap_loss,
    keypoint_loss,
    nearest_symmetric_labels,
    smoothness_loss,
    token_loss,
    token_weight,
)
from talon.model.tokens import patch_centres

CFG = TokenLossConfig()


def _reference_token_loss(tokens: np.ndarray, keypoints: np.ndarray, vis: np.ndarray, grid: tuple[int, int],
                          sigma: float = 0.35, tau: float = 0.1, w_div: float = 0.05) -> tuple[float, float]:
    """Eq. (4)-(8) written out in numpy for one frame: tokens (P, D), keypoints (K, 2), vis (K,)."""
    hp, wp = grid
    centres = np.array([[(2 * j + 1) / wp - 1, (2 * i + 1) / hp - 1] for i in range(hp) for j in range(wp)])
    f_bar = tokens / np.linalg.norm(tokens, axis=1, keepdims=True)
    kls, q_hats = [], []
    for k in np.flatnonzero(vis):
        w = np.exp(-((centres - keypoints[k]) ** 2).sum(1) / (2 * sigma**2))
        q = w / w.sum()
        mu = (q[:, None] * f_bar).sum(0)
        mu /= np.linalg.norm(mu)
        e = np.exp(f_bar @ mu / tau)
        q_hat = e / e.sum()
        kls.append(float((q * np.log(q / q_hat)).sum()))
        q_hats.append(q_hat)
    n = len(q_hats)
    overlap = sum(float(q_hats[i] @ q_hats[j]) for i in range(n) for j in range(n) if i != j)
    align, div = float(np.mean(kls)), overlap / n**2
    return align + w_div * div, div


def test_token_loss_matches_hand_computation_on_a_2x2_grid() -> None:
    grid = (2, 2)
    tokens = np.array([[1.0, 0.0, 0.0], [0.0, 2.0, 0.0], [0.0, 0.5, 0.5], [0.0, 0.0, 3.0]])
    keypoints = np.array([[-0.5, -0.5], [0.5, 0.5], [0.1, -0.2]])
    vis = np.array([True, True, False])
    want_total, want_div = _reference_token_loss(tokens, keypoints, vis, grid)
    terms = token_loss(torch.tensor(tokens, dtype=torch.float32)[None, None],
                       torch.tensor(keypoints, dtype=torch.float32)[None, None], torch.tensor(vis)[None, None],
                       grid, CFG)
    assert float(terms.total) == pytest.approx(want_total, rel=1e-5)
    assert float(terms.div) == pytest.approx(want_div, rel=1e-5)
    assert want_div > 0


def test_uniform_tokens_give_log_p_minus_prior_entropy() -> None:
    # All tokens equal: q_hat is uniform, so KL(q || q_hat) = log P - H(q), independent of the tokens.
    grid = (2, 2)
    q = np.exp(-np.array([0.0, 1.0, 1.0, 2.0]) / (2 * 0.35**2))
    q /= q.sum()
    want = math.log(4) + float((q * np.log(q)).sum())
    terms = token_loss(torch.ones(1, 1, 4, 5), torch.tensor([[[[-0.5, -0.5]]]]), torch.ones(1, 1, 1), grid, CFG)
    assert float(terms.align) == pytest.approx(want, rel=1e-5)
    assert float(terms.div) == 0.0  # one visible keypoint: no pairs


def test_tokens_peaked_at_the_keypoints_score_lower_than_uniform_tokens() -> None:
    grid = (4, 4)
    keypoints = torch.tensor([[-0.6, -0.5], [0.7, 0.2], [-0.1, 0.6]])
    centres = patch_centres(*grid)
    # Each token points towards the keypoints it is close to: a geometry-aware representation.
    near = torch.exp(-((centres[:, None] - keypoints[None]) ** 2).sum(-1) / (2 * 0.2**2))  # (P, K)
    peaked = torch.cat([near, 0.05 * torch.ones(16, 1)], dim=1)
    vis = torch.ones(1, 1, 3, dtype=torch.bool)
    good = token_loss(peaked[None, None], keypoints[None, None], vis, grid, CFG)
    uniform = token_loss(torch.ones(1, 1, 16, 4), keypoints[None, None], vis, grid, CFG)
    assert float(good.align) < float(uniform.align) - 0.1
    assert float(good.total) < float(uniform.total)


def test_diversity_is_zero_for_disjoint_distributions_and_counts_self_pairs() -> None:
    disjoint = torch.tensor([[[0.5, 0.5, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0], [0.0, 0.0, 0.0, 1.0]]])
    assert float(diversity_loss(disjoint, torch.ones(1, 3))) == 0.0
    same = torch.full((1, 3, 4), 0.25)
    # Visible keypoints 0 and 1: overlap 0.25 for each of the 2 ordered pairs, over |V|^2 = 4 pairs.
    assert float(diversity_loss(same, torch.tensor([[True, True, False]]))) == pytest.approx(2 * 0.25 / 4)


def test_token_loss_without_visible_keypoints_is_zero_not_nan() -> None:
    terms = token_loss(torch.randn(1, 2, 4, 8), torch.zeros(1, 2, 3, 2), torch.zeros(1, 2, 3), (2, 2), CFG)
    assert float(terms.total) == 0.0


def test_keypoint_loss_is_smooth_l1_over_visible_keypoints() -> None:
    pred = torch.tensor([[[[0.01, 0.0], [0.1, 0.0], [5.0, 5.0]]]])
    target = torch.zeros(1, 1, 3, 2)
    vis = torch.tensor([[[True, True, False]]])
    # 0.5 d^2 / beta below beta = 0.02, d - beta / 2 above; the invisible keypoint is ignored.
    want = (0.5 * 0.01**2 / 0.02 + (0.1 - 0.01)) / 2
    assert float(keypoint_loss(pred, target, vis, beta=0.02)) == pytest.approx(want, rel=1e-5)


def test_heatmap_loss_is_zero_for_the_target_itself_and_positive_otherwise() -> None:
    target = torch.tensor([[[[0.1, -0.2], [0.5, 0.4]]]])
    vis = torch.ones(1, 1, 2)
    logits = torch.log(gaussian_heatmaps(target, 16, 16, 2.0, 1.5))
    assert float(heatmap_loss(logits, target, vis, 2.0, 1.5)) == pytest.approx(0.0, abs=1e-6)
    assert float(heatmap_loss(torch.zeros_like(logits), target, vis, 2.0, 1.5)) > 1.0


def test_sharpened_target_is_a_normalised_gaussian_with_sigma_over_sqrt_of_the_exponent() -> None:
    hm = gaussian_heatmaps(torch.tensor([[0.0625, 0.0625]]), 16, 16, sigma_px=2.0, sharpen=1.5)[0]
    assert float(hm.sum()) == pytest.approx(1.0, rel=1e-6)
    # Normalised (0.0625, 0.0625) on 16 px is pixel (8, 8); one pixel away the ratio is exp(-1.5 / (2 * 4)).
    assert float(hm[8, 8]) == float(hm.max())
    assert float(hm[8, 9] / hm[8, 8]) == pytest.approx(math.exp(-1.5 / 8.0), rel=1e-5)


def test_smoothness_penalises_acceleration_only_where_visible() -> None:
    t = torch.arange(5, dtype=torch.float32)
    linear = torch.stack([0.1 * t, -0.2 * t], dim=-1)[None, :, None]  # (1, 5, 1, 2)
    vis = torch.ones(1, 5, 1)
    assert float(smoothness_loss(linear, vis)) == pytest.approx(0.0, abs=1e-10)
    quadratic = torch.stack([0.05 * t**2, torch.zeros(5)], dim=-1)[None, :, None]
    assert float(smoothness_loss(quadratic, vis)) == pytest.approx(0.1**2, rel=1e-5)
    jump = linear.clone()
    jump[0, 2, 0, 0] += 1.0
    hidden = vis.clone()
    hidden[0, 2] = 0  # every triple containing frame 2 is masked out
    assert float(smoothness_loss(jump, hidden)) == pytest.approx(0.0, abs=1e-10)
    assert float(smoothness_loss(linear[:, :2], vis[:, :2])) == 0.0


def test_token_weight_schedule() -> None:
    w = [token_weight(e, warmup_epochs=5, epochs=150, cfg=CFG) for e in range(150)]
    assert w[:5] == [0.0] * 5
    assert w[5] == pytest.approx(0.3) and w[149] == pytest.approx(0.1)
    assert w[77] == pytest.approx(0.2)  # halfway through the cosine
    assert all(a >= b for a, b in itertools.pairwise(w[5:]))
    assert token_weight(200, 5, 150, CFG) == pytest.approx(0.1)
    assert token_weight(3, 3, 4, CFG) == pytest.approx(0.3)
    assert token_weight(10, 5, 150, TokenLossConfig(enabled=False)) == 0.0


def test_symmetric_loss_takes_the_nearest_symmetric_labelling() -> None:
    # Two keypoints swapped by a symmetry: a prediction of the swapped pose costs nothing with the symmetry
    # and as much as the swap itself without it.
    target = torch.tensor([[[[-0.5, 0.0], [0.5, 0.0]]]])
    vis = torch.ones(1, 1, 2, dtype=torch.bool)
    swapped = target[:, :, [1, 0]]
    logits = torch.log(gaussian_heatmaps(swapped, 16, 16, 2.0, 1.5))
    perms = torch.tensor([[0, 1], [1, 0]])
    labels, seen = nearest_symmetric_labels(logits, target, vis, perms, 2.0, 1.5)
    torch.testing.assert_close(labels, swapped)
    assert bool(seen.all())
    assert float(heatmap_loss(logits, labels, seen, 2.0, 1.5)) == pytest.approx(0.0, abs=1e-6)
    assert float(heatmap_loss(logits, target, vis, 2.0, 1.5)) > 1.0
    # The identity wins when the prediction is the labelled pose.
    same, _ = nearest_symmetric_labels(torch.log(gaussian_heatmaps(target, 16, 16, 2.0, 1.5)), target, vis, perms,
                                       2.0, 1.5)
    torch.testing.assert_close(same, target)


def test_the_chosen_labelling_is_the_one_of_least_heatmap_loss_with_hidden_keypoints() -> None:
    """Against the definition, labelling by labelling: each clip's choice is the permutation whose relabelled
    targets give `heatmap_loss` its least value, with some keypoints hidden in some frames (the 4 rotations of
    a square's corners about its normal, random predictions)."""
    gen = torch.Generator().manual_seed(3)
    logits = torch.randn(5, 3, 4, 16, 16, generator=gen) * 3.0
    target = torch.rand(5, 3, 4, 2, generator=gen) * 1.6 - 0.8
    vis = torch.rand(5, 3, 4, generator=gen) > 0.3
    perms = torch.tensor([[0, 1, 2, 3], [1, 2, 3, 0], [2, 3, 0, 1], [3, 0, 1, 2]])
    labels, seen = nearest_symmetric_labels(logits, target, vis, perms, 2.0, 1.5)
    for b in range(5):
        losses = [float(heatmap_loss(logits[b:b + 1], target[b:b + 1, :, g], vis[b:b + 1, :, g], 2.0, 1.5))
                  for g in perms]
        g = perms[min(range(4), key=losses.__getitem__)]
        torch.testing.assert_close(labels[b], target[b][:, g])
        assert torch.equal(seen[b], vis[b][:, g])
