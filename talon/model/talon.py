"""TALON assembled: frozen DINOv3 backbone, spatiotemporal adapters in its last `L` blocks, temporal decoder, DSNT.

The backbone is split at the first adapted block (`depth - L`: block 4 of 12 for L = 8): `prefix` runs the
blocks before it without autograd (its output can be cached across epochs, the images never change), `suffix`
runs the adapted blocks, the final norm, the decoder and DSNT. `forward(clip) == suffix(prefix(clip))`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import partial
from typing import Any

import torch
from torch import Tensor, nn

from talon.config.schema import ModelConfig
from talon.model.adapter import WIRING, SpatioTemporalAdapter, adapted_blocks, build_adapters
from talon.model.backbone import DinoV3ViT, build_backbone
from talon.model.decoder import HeatmapDecoder, decoded_positions
from talon.model.dense import DenseHead
from talon.model.dsnt import dsnt, mass_near, peak_expectation
from talon.model.tokens import TokenGrid, fold_time, unfold_time
from talon.model.weights import WeightsError, load_backbone_weights, load_strictly, resolve_weights, weights_sha256

TRAINABLE_PREFIXES = ("adapters.", "decoder.", "dense_head.")
FINE_TUNE_PREFIXES = ("backbone.", *TRAINABLE_PREFIXES)


@dataclass
class TalonOutput:
    """Model outputs for a clip of `B x T` frames with `K` keypoints and a `Hp x Wp` patch grid.

    logits `(B, T, K, 8 Hp, 8 Wp)` (compute dtype; `T` is `tail` for `suffix(tail=...)`, here and in the
    heatmaps, coords, keypoints, confidence and dense maps), heatmaps: their spatial softmax (float32), coords
    `(B, T, K, 2)` DSNT `(x, y)` in [-1, 1] (float32; what the losses use), keypoints `(B, T, K, 2)` the read-out
    PnP uses (`model.decoder.readout`: `coords` itself, or `peak_expectation`; no gradient), confidence
    `(B, T, K)` heatmap mass within 3 heatmap pixels of `keypoints` (no gradient), adapter_tokens: the patch
    tokens `(B, T, P, D)` each adapter outputs, in block order (empty without adapters), grid `(Hp, Wp)`, dense:
    the dense head's `(B, T, 4, 4 Hp, 4 Wp)` (float32; None without `model.dense_head`).
    """

    logits: Tensor
    heatmaps: Tensor
    coords: Tensor
    keypoints: Tensor
    confidence: Tensor
    adapter_tokens: list[Tensor]
    grid: tuple[int, int]
    dense: Tensor | None = None


class TalonModel(nn.Module):
    def __init__(self, cfg: ModelConfig, num_keypoints: int, backbone: DinoV3ViT, backbone_seed: int = 0) -> None:
        super().__init__()
        if num_keypoints < 1:
            raise ValueError(f"num_keypoints: {num_keypoints} must be >= 1")
        self.cfg = cfg
        self.num_keypoints = num_keypoints
        self.backbone_seed = backbone_seed
        self.backbone = backbone.requires_grad_(cfg.backbone.trainable).eval()
        # DINOv3's mask token only replaces masked patches in its own pretraining; no input here is masked.
        self.backbone.mask_token.requires_grad_(False)
        adapted = adapted_blocks(cfg.backbone, cfg.adapter)
        self.first_adapted = adapted[0] if adapted else cfg.backbone.depth
        self.slot = WIRING[cfg.adapter.placement]  # the Block hook the adapters fill; None: no adapters
        self.adapters = build_adapters(cfg.backbone, cfg.adapter)
        self.decoder = HeatmapDecoder(cfg.backbone.embed_dim, num_keypoints, cfg.decoder)
        self.dense_head = DenseHead(cfg.backbone.embed_dim) if cfg.dense_head else None

    def train(self, mode: bool = True) -> TalonModel:
        """Adapters and decoder follow `mode`; the frozen backbone always stays in `eval()` (a fine-tuned one
        follows `mode` too)."""
        super().train(mode)
        if not self.cfg.backbone.trainable:
            self.backbone.eval()
        return self

    def prefix(self, clip: Tensor) -> Tensor:
        """`clip (B, T, 3, S, S)` RGB in [0, 1] -> tokens `(B, T, n_prefix + P, D)` entering the first adapted block.
        A frozen backbone runs these blocks without autograd; a fine-tuned one with it."""
        if clip.ndim != 5 or clip.shape[2] != 3:
            raise ValueError(f"clip: expected (B, T, 3, H, W) RGB in [0, 1], got shape {tuple(clip.shape)}")
        with torch.set_grad_enabled(self.cfg.backbone.trainable and torch.is_grad_enabled()):
            x, rope, _ = self.backbone.embed(fold_time(clip))
            for block in self.backbone.blocks[: self.first_adapted]:
                x = block(x, rope)
        return unfold_time(x, clip.shape[1])

    def suffix(self, tokens: Tensor, grid: tuple[int, int] | None = None, tail: int | None = None) -> TalonOutput:
        """Prefix tokens `(B, T, n_prefix + P, D)` (any float dtype) -> outputs. `grid (Hp, Wp)` defaults to a
        square grid. `tail`: decode only the last `tail` positions (the stream's window needs its last), whose
        logits, heatmaps, coords, confidence and dense maps are then `(B, tail, ...)`; adapter tokens stay `T`."""
        batch, frames, length, _ = tokens.shape
        kept = decoded_positions(tail, frames)  # checked before any block runs
        grid = grid or self._square_grid(length)
        layout = self.backbone.token_grid(frames, grid)
        rope = self.backbone.rope_embed(*grid)
        adapter_tokens: list[Tensor] = []
        # A cache may hold bf16 tokens; the frozen weights' dtype keeps LayerNorm and residual adds consistent.
        x = fold_time(tokens).to(self.backbone.norm.weight.dtype)  # (B * T, n_prefix + P, D)
        # With a tail the last block keeps the frames the decoder reads: the tail and its temporal neighbours.
        seen = min(frames, kept + self.decoder.reach)
        blocks = list(zip(self.backbone.blocks[self.first_adapted :], self.adapters, strict=True))
        for i, (block, adapter) in enumerate(blocks):
            hook = partial(self._adapt, adapter, layout, adapter_tokens)
            keep = last_rows(batch, frames, seen, x.device) if i == len(blocks) - 1 and seen < frames else None
            x = block(x, rope, keep=keep, **{self.slot: hook})
        x = self.backbone.norm(x)
        patches = unfold_time(x[:, layout.n_prefix :], x.shape[0] // batch)  # (B, T or seen, P, D)
        logits = self.decoder(patches, grid, tail)  # (B, T', K, 8 Hp, 8 Wp)
        heatmaps, coords = dsnt(logits)
        keypoints = peak_expectation(heatmaps) if self.cfg.decoder.readout == "peak" else coords.detach()
        decoded = patches[:, patches.shape[1] - kept :]  # (B, T', P, D)
        dense = self.dense_head(decoded, grid) if self.dense_head is not None else None
        return TalonOutput(logits=logits, heatmaps=heatmaps, coords=coords, keypoints=keypoints,
                           confidence=mass_near(heatmaps, keypoints), adapter_tokens=adapter_tokens, grid=grid,
                           dense=dense)

    def forward(self, clip: Tensor) -> TalonOutput:
        """`clip (B, T, 3, S, S)` RGB in [0, 1], `S` a multiple of 16 -> `TalonOutput`."""
        size = self.backbone.patch_size
        return self.suffix(self.prefix(clip), (clip.shape[-2] // size, clip.shape[-1] // size))

    @staticmethod
    def _adapt(adapter: SpatioTemporalAdapter, layout: TokenGrid, sink: list[Tensor], x: Tensor) -> Tensor:
        """Run one adapter on `(B * T, L, D)` tokens and keep its patch tokens `(B, T, P, D)` for `L_tok`."""
        y = adapter(x, layout)
        sink.append(unfold_time(y[:, layout.n_prefix :], layout.frames))
        return y

    def _square_grid(self, length: int) -> tuple[int, int]:
        patches = length - self.backbone.n_prefix
        side = math.isqrt(max(patches, 0))
        if side * side != patches or patches == 0:
            raise ValueError(f"suffix: {patches} patch tokens do not form a square grid; pass grid=(Hp, Wp)")
        return side, side

    def trainable_state_dict(self) -> dict[str, Tensor]:
        """Adapter, decoder and dense-head weights (the frozen backbone is named by `backbone_identity`), plus the
        backbone's when it is fine-tuned."""
        prefixes = FINE_TUNE_PREFIXES if self.cfg.backbone.trainable else TRAINABLE_PREFIXES
        return {k: v for k, v in self.state_dict().items() if k.startswith(prefixes)}

    def load_trainable_state_dict(self, state: dict[str, Tensor], source: str = "trainable state dict") -> None:
        """Load what `trainable_state_dict` returned, strictly: missing, unexpected or mis-shaped keys raise
        `WeightsError` naming `source` (the checkpoint). The frozen part is loaded as it already is."""
        prefixes = FINE_TUNE_PREFIXES if self.cfg.backbone.trainable else TRAINABLE_PREFIXES
        frozen = {k: v for k, v in self.state_dict().items() if not k.startswith(prefixes)}
        foreign = sorted(set(state) & set(frozen))
        if foreign:
            raise WeightsError(f"{source}: holds weights of the frozen backbone {foreign[:3]}")
        load_strictly(self, {**frozen, **state}, source)

    def backbone_identity(self) -> dict[str, Any]:
        """`{'weights': path, 'sha256': ...}`, or the seed of a randomly initialised backbone."""
        weights = self.cfg.backbone.weights
        if weights is None:
            return {"weights": None, "sha256": None, "random_seed": self.backbone_seed}
        return {"weights": str(resolve_weights(weights).resolve()), "sha256": weights_sha256(weights),
                "random_seed": None}


def last_rows(batch: int, frames: int, last: int, device: torch.device) -> Tensor:
    """Row indices `(B * last,)` of the last `last` frames of each clip in a time-folded `(B * T, ...)` tensor."""
    return (torch.arange(frames - last, frames, device=device) + frames * torch.arange(batch, device=device)[:, None]
            ).flatten()


def build_model(cfg: ModelConfig, num_keypoints: int, *, load_weights: bool = True, seed: int = 0) -> TalonModel:
    """TALON from config. The backbone loads `cfg.backbone.weights` when set (and `load_weights`), otherwise it
    is randomly initialised from `seed` (the same seed gives the same backbone). Adapters and decoder use
    PyTorch's default initialisation from the global RNG. Works under `torch.device('meta')` for counting."""
    backbone = build_backbone(cfg.backbone, seed)
    if cfg.backbone.weights is not None and load_weights:
        load_backbone_weights(backbone, cfg.backbone.weights, cfg.backbone)
    return TalonModel(cfg, num_keypoints, backbone, backbone_seed=seed)
