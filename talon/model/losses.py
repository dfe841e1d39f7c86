"""Training losses (paper eq. 4-8 and 10): keypoint, heatmap, token alignment and trajectory smoothness.

Shapes: keypoints `(B, T, K, 2)` as `(x, y)` in the crop's DSNT normalisation [-1, 1], visibility `(B, T, K)`
(bool or 0/1), heatmap logits `(B, T, K, Hw, Ww)`, adapter tokens `(B, T, P, D)`. Every loss runs in float32
(autocast disabled) and averages over visible keypoints; with none visible it is 0, not NaN.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import torch
import torch.nn.functional as F
from torch import Tensor

from talon.config.schema import LossConfig, TokenLossConfig
from talon.model.dense import dense_loss
from talon.model.tokens import fold_time, normalized_centres, patch_centres

if TYPE_CHECKING:
    from talon.model.talon import TalonOutput


def _masked_mean(values: Tensor, weights: Tensor) -> Tensor:
    return (values * weights).sum() / weights.sum().clamp(min=1.0)


def gaussian_log_heatmaps(coords: Tensor, height: int, width: int, sigma_px: float, sharpen: float = 1.0) -> Tensor:
    """Log of the normalised target `G ** sharpen / sum(G ** sharpen)`, `G = exp(-d^2 / (2 sigma^2))` with `d`
    in heatmap pixels from `coords (..., 2)` -> `(..., H, W)` float32. Built in log space (a log-softmax), so
    far pixels never underflow to log(0)."""
    coords = coords.float()
    dx = (normalized_centres(width, coords.device) - coords[..., 0:1]) * (width / 2.0)  # (..., W) pixels
    dy = (normalized_centres(height, coords.device) - coords[..., 1:2]) * (height / 2.0)  # (..., H)
    logits = -sharpen * (dy[..., :, None] ** 2 + dx[..., None, :] ** 2) / (2.0 * sigma_px**2)
    return torch.log_softmax(logits.flatten(-2), dim=-1).unflatten(-1, (height, width))


def gaussian_heatmaps(coords: Tensor, height: int, width: int, sigma_px: float, sharpen: float = 1.0) -> Tensor:
    """The target heatmaps themselves (probabilities, each map sums to 1); see `gaussian_log_heatmaps`."""
    return gaussian_log_heatmaps(coords, height, width, sigma_px, sharpen).exp()


def keypoint_loss(pred: Tensor, target: Tensor, visibility: Tensor, beta: float) -> Tensor:
    """`L_kp`: smooth-L1 (`beta` in normalised units) summed over (x, y), averaged over visible keypoints."""
    per_kp = F.smooth_l1_loss(pred.float(), target.float(), beta=beta, reduction="none").sum(-1)
    return _masked_mean(per_kp, visibility.float())


def heatmap_loss(logits: Tensor, target: Tensor, visibility: Tensor, sigma_px: float, sharpen: float) -> Tensor:
    """`L_hm`: `KL(target || softmax(logits))` per map, averaged over visible keypoints; targets are sharpened
    Gaussians around `target (B, T, K, 2)`."""
    height, width = logits.shape[-2:]
    log_p = torch.log_softmax(logits.float().flatten(-2), dim=-1)
    log_t = gaussian_log_heatmaps(target, height, width, sigma_px, sharpen).flatten(-2)
    kl = F.kl_div(log_p, log_t, reduction="none", log_target=True).sum(-1)  # (B, T, K)
    return _masked_mean(kl, visibility.float())


def token_prior(keypoints: Tensor, grid: tuple[int, int], sigma: float) -> Tensor:
    """Log of eq. (4): `q_k(p)` over patch centres `p_p` -> `(N, K, P)` from `keypoints (N, K, 2)`."""
    centres = patch_centres(*grid, device=keypoints.device)  # (P, 2)
    d2 = ((keypoints.float()[:, :, None, :] - centres) ** 2).sum(-1)  # (N, K, P)
    return torch.log_softmax(-d2 / (2.0 * sigma**2), dim=-1)


def predicted_token_distribution(tokens: Tensor, log_q: Tensor, tau: float, detach_prototype: bool = False) -> Tensor:
    """Log of eq. (6): softmax over patches of `<f_bar_p, mu_k> / tau` with the prototype of eq. (5),
    `mu_k = normalize(sum_p q_k(p) f_bar_p)` (no gradient through `mu_k` with `detach_prototype`).
    tokens `(N, P, D)`, log_q `(N, K, P)` -> `(N, K, P)`."""
    f_bar = F.normalize(tokens.float(), dim=-1)
    mu = F.normalize(log_q.exp() @ f_bar, dim=-1)  # (N, K, D)
    if detach_prototype:
        mu = mu.detach()
    return torch.log_softmax(mu @ f_bar.transpose(1, 2) / tau, dim=-1)


def alignment_loss(log_q: Tensor, log_q_hat: Tensor, visibility: Tensor) -> Tensor:
    """Eq. (7): `KL(q_k || q_hat_k)` averaged over the visible keypoints of all frames."""
    kl = F.kl_div(log_q_hat, log_q, reduction="none", log_target=True).sum(-1)  # (N, K)
    return _masked_mean(kl, visibility.float())


def diversity_loss(q_hat: Tensor, visibility: Tensor) -> Tensor:
    """Eq. (8): overlap `sum_p q_hat_i(p) q_hat_j(p)` over visible pairs `i != j`, divided by `|V|^2` (pairs
    including self-pairs), both summed over frames. q_hat `(N, K, P)`, visibility `(N, K)`."""
    v = visibility.float()
    pairs = v[:, :, None] * v[:, None, :]  # (N, K, K)
    off_diagonal = pairs * (1.0 - torch.eye(v.shape[-1], device=v.device))
    overlap = q_hat.float() @ q_hat.float().transpose(1, 2)  # (N, K, K)
    return (overlap * off_diagonal).sum() / pairs.sum().clamp(min=1.0)


@dataclass
class TokenLossTerms:
    total: Tensor
    align: Tensor
    div: Tensor


def token_loss(tokens: Tensor, keypoints: Tensor, visibility: Tensor, grid: tuple[int, int],
               cfg: TokenLossConfig) -> TokenLossTerms:
    """`L_tok = L_align + w_div L_div` for adapter tokens `(B, T, P, D)` and keypoints `(B, T, K, 2)`."""
    with torch.autocast(device_type=tokens.device.type, enabled=False):
        vis = fold_time(visibility)
        log_q = token_prior(fold_time(keypoints), grid, cfg.sigma)
        log_q_hat = predicted_token_distribution(fold_time(tokens), log_q, cfg.tau, cfg.detach_prototype)
        align = alignment_loss(log_q, log_q_hat, vis)
        div = diversity_loss(log_q_hat.exp(), vis)
        return TokenLossTerms(total=align + cfg.w_div * div, align=align, div=div)


def smoothness_loss(coords: Tensor, visibility: Tensor, target: Tensor | None = None) -> Tensor:
    """`L_smooth`: squared second differences `|k_{t+1} - 2 k_t + k_{t-1}|^2` of trajectories `(B, T, K, 2)`,
    averaged over triples of frames where the keypoint is visible in all three; 0 if T < 3. The trajectory is
    the prediction `coords`, or its error `coords - target` when `target` is given."""
    c, v = coords.float(), visibility.float()
    if target is not None:
        c = c - target.float()
    accel = c[:, 2:] - 2.0 * c[:, 1:-1] + c[:, :-2]  # (B, T - 2, K, 2)
    mask = v[:, 2:] * v[:, 1:-1] * v[:, :-2]
    return _masked_mean(accel.pow(2).sum(-1), mask)


def token_weight(epoch: int, warmup_epochs: int, epochs: int, cfg: TokenLossConfig) -> float:
    """`lambda_tok` at 0-based `epoch`: 0 while `epoch < warmup_epochs` (or the loss is disabled), then a
    cosine from `weight_start` (first epoch after warm-up) to `weight_end` (last epoch, `epochs - 1`)."""
    if not cfg.enabled or epoch < warmup_epochs:
        return 0.0
    progress = min(1.0, (epoch - warmup_epochs) / max(1, epochs - 1 - warmup_epochs))
    return cfg.weight_end + (cfg.weight_start - cfg.weight_end) * 0.5 * (1.0 + math.cos(math.pi * progress))


@dataclass
class LossTerms:
    """Weighted total and the unweighted terms (scalars)."""

    total: Tensor
    kp: Tensor
    hm: Tensor
    tok: Tensor
    smooth: Tensor
    dense: Tensor

    NAMES = ("loss", "loss_kp", "loss_hm", "loss_tok", "loss_smooth", "loss_dense")  # the keys of `as_dict`

    def stacked(self) -> Tensor:
        """The terms in `NAMES` order as one detached float32 `(6,)` tensor on their device (a loop sums it over
        steps without a host sync per step)."""
        terms = (self.total, self.kp, self.hm, self.tok, self.smooth, self.dense)
        return torch.stack([v.detach().float().reshape(()) for v in terms])

    def as_dict(self) -> dict[str, float]:
        """`{'loss': ..., 'loss_kp': ..., ...}` (`NAMES`) as floats for logging."""
        return dict(zip(self.NAMES, self.stacked().tolist(), strict=True))


def adapter_token_loss(output: TalonOutput, keypoints: Tensor, visibility: Tensor, cfg: TokenLossConfig) -> Tensor:
    """`L_tok` on the last adapter's tokens (`source='last'`) or averaged over all adapters (`'mean'`);
    0 without adapters or with the loss disabled."""
    tokens = output.adapter_tokens if cfg.source == "mean" else output.adapter_tokens[-1:]
    if not cfg.enabled or not tokens:
        return output.coords.new_zeros((), dtype=torch.float32)
    terms = [token_loss(t, keypoints, visibility, output.grid, cfg).total for t in tokens]
    return torch.stack(terms).mean()


@torch.no_grad()
def nearest_symmetric_labels(logits: Tensor, keypoints: Tensor, visibility: Tensor, symmetries: Tensor,
                             sigma_px: float, sharpen: float) -> tuple[Tensor, Tensor]:
    """Relabel each clip's targets by the keypoint permutation `symmetries (G, K)` (see
    `talon.geometry.symmetry`) whose heatmap loss over the clip is least, so the loss is the minimum over the
    model's symmetric poses. One permutation per clip: a clip shows one craft. Returns the relabelled
    `keypoints (B, T, K, 2)` and `visibility (B, T, K)`.

    A permutation only pairs targets with channels, so the K target maps are built once (not G x K) and each of
    the K x K pairings' KL is computed once: `KL(t_j || p_k) = sum t_j log t_j - sum t_j log p_k`; permutation
    `g` costs the sum over `k` of the pairing `(symmetries[g, k], k)`, over the clip's frames where target
    `symmetries[g, k]` is seen."""
    height, width = logits.shape[-2:]
    log_p = torch.log_softmax(logits.float().flatten(-2), dim=-1)  # (B, T, K, HW)
    log_t = gaussian_log_heatmaps(keypoints, height, width, sigma_px, sharpen).flatten(-2)  # (B, T, K, HW)
    t = log_t.exp()
    pairing = (t * log_t).sum(-1)[..., None] - torch.einsum("btjx,btkx->btjk", t, log_p)  # (B, T, K_target, K)
    pairing = pairing * visibility.float()[..., None]
    channels = torch.arange(symmetries.shape[1], device=symmetries.device)
    kl = pairing[:, :, symmetries, channels].sum((1, 3))  # (B, G)
    best = kl.argmin(dim=1)  # (B,)
    batch = torch.arange(len(best), device=best.device)
    return keypoints[:, :, symmetries][batch, :, best], visibility[:, :, symmetries][batch, :, best]


def talon_loss(output: TalonOutput, keypoints: Tensor, visibility: Tensor, cfg: LossConfig,
               tok_weight: float, symmetries: Tensor | None = None, dense: Tensor | None = None,
               frames: Tensor | None = None) -> LossTerms:
    """Eq. (10), the total loss of the implementation details:
    `L = w_kp L_kp + w_hm L_hm + tok_weight L_tok + w_smooth L_smooth` (`tok_weight` from `token_weight`).
    With `symmetries (G, K)` (`cfg.symmetric`), the targets are first relabelled to the nearest symmetric pose.
    With a dense head, `+ w_dense L_dense` on the encoded dense labels `dense (B, T, S, S, 4)` of the frames
    `frames (B, T)` bool marks (all by default; `talon.model.dense`)."""
    if symmetries is not None:
        keypoints, visibility = nearest_symmetric_labels(output.logits, keypoints, visibility, symmetries,
                                                         cfg.hm_sigma, cfg.hm_sharpen)
    kp = keypoint_loss(output.coords, keypoints, visibility, cfg.kp_beta)
    hm = heatmap_loss(output.logits, keypoints, visibility, cfg.hm_sigma, cfg.hm_sharpen)
    zero = kp.new_zeros(())
    tok = adapter_token_loss(output, keypoints, visibility, cfg.token) if tok_weight > 0 else zero
    smooth = smoothness_loss(output.coords, visibility, keypoints if cfg.smooth_on == "error" else None)
    dense_term = zero
    if output.dense is not None:
        if dense is None:
            raise ValueError("talon_loss: the model has a dense head but the batch has no dense labels")
        owned = frames if frames is not None else torch.ones(dense.shape[:2], dtype=torch.bool, device=dense.device)
        dense_term = dense_loss(output.dense, dense, owned, cfg.dense_kind)
    total = (cfg.kp_weight * kp + cfg.hm_weight * hm + tok_weight * tok + cfg.smooth_weight * smooth
             + cfg.dense_weight * dense_term)
    return LossTerms(total=total, kp=kp, hm=hm, tok=tok, smooth=smooth, dense=dense_term)
