"""The DINOv3 ViT architecture (ViT-S/16, ViT-B/16 and tiny test sizes), parameter names as in the official code.

Conventions of the official implementation kept here (and checked against transformers' `DINOv3ViTModel`):
- tokens are `[CLS, 4 storage (register) tokens, Hp * Wp patch tokens]`;
- axial RoPE on the patch tokens only: patch centres normalised separately per axis to `(2i + 1) / n - 1`,
  angles `2 pi c / period` for `c` in `(y, x)`, `periods = base ** (4 i / head_dim)`, `i < head_dim / 4`
  (stored in the checkpoint, rounded to bf16 in official files: loaded, never recomputed), applied in fp32;
- the k-part of `qkv.bias` is multiplied by the `bias_mask` buffer (zeros);
- pre-norm blocks with LayerScale, exact GELU MLP, one final LayerNorm over all tokens.
No coordinate jitter is implemented: the backbone is frozen and only ever runs as in `eval()`.
Input images are RGB in [0, 1]; `embed` applies the ImageNet normalisation (the only place it happens).
"""

from __future__ import annotations

import math
from collections.abc import Callable

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from talon.config.schema import BackboneConfig
from talon.model.tokens import TokenGrid, normalized_centres

IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)
INIT_STD = 0.02

TokenHook = Callable[[Tensor], Tensor]
Rope = tuple[Tensor, Tensor]


def _identity(x: Tensor) -> Tensor:
    return x


class LinearKMaskedBias(nn.Linear):
    """The fused `qkv` projection `D -> 3D` whose bias is multiplied by `bias_mask` (1 for q, v; 0 for k)."""

    def __init__(self, dim: int) -> None:
        super().__init__(dim, 3 * dim)
        self.register_buffer("bias_mask", torch.cat([torch.ones(dim), torch.zeros(dim), torch.ones(dim)]))

    def forward(self, x: Tensor) -> Tensor:
        return F.linear(x, self.weight, self.bias * self.bias_mask.to(self.bias.dtype))


class RopePositionEmbedding(nn.Module):
    """`(sin, cos)`, each `(Hp * Wp, head_dim)` float32, for a patch grid of `Hp x Wp`."""

    def __init__(self, head_dim: int, base: float) -> None:
        super().__init__()
        if head_dim % 4:
            raise ValueError(f"RoPE: head_dim {head_dim} must be a multiple of 4")
        self.register_buffer("periods", base ** (4.0 * torch.arange(head_dim // 4, dtype=torch.float32) / head_dim))

    def forward(self, height: int, width: int) -> Rope:
        device = self.periods.device
        ys, xs = normalized_centres(height, device), normalized_centres(width, device)
        coords = torch.stack(torch.meshgrid(ys, xs, indexing="ij"), dim=-1).reshape(-1, 2)  # (P, 2) as (y, x)
        angles = 2.0 * math.pi * coords[:, :, None] / self.periods.float()[None, None, :]  # (P, 2, hd/4)
        angles = angles.flatten(1, 2).tile(2)  # (P, hd): [y freqs, x freqs] twice, for rotate-half pairs
        return torch.sin(angles), torch.cos(angles)


def apply_rope(x: Tensor, rope: Rope) -> Tensor:
    """Rotate the last `P` tokens of `x (N, heads, L, hd)` in fp32; the `L - P` prefix tokens pass unchanged."""
    sin, cos = rope
    n_prefix = x.shape[-2] - sin.shape[0]
    patches = x[..., n_prefix:, :].float()
    first, second = patches.chunk(2, dim=-1)
    rotated = patches * cos + torch.cat([-second, first], dim=-1) * sin
    return torch.cat([x[..., :n_prefix, :], rotated.to(x.dtype)], dim=-2)


class Attention(nn.Module):
    def __init__(self, dim: int, num_heads: int) -> None:
        super().__init__()
        self.num_heads = num_heads
        self.qkv = LinearKMaskedBias(dim)
        self.proj = nn.Linear(dim, dim)

    def forward(self, x: Tensor, rope: Rope) -> Tensor:
        """`x (N, L, D)` -> `(N, L, D)`."""
        n, length, dim = x.shape
        qkv = self.qkv(x).reshape(n, length, 3, self.num_heads, dim // self.num_heads)
        q, k, v = qkv.permute(2, 0, 3, 1, 4)  # each (N, heads, L, hd)
        out = F.scaled_dot_product_attention(apply_rope(q, rope), apply_rope(k, rope), v)
        return self.proj(out.transpose(1, 2).reshape(n, length, dim))


class LayerScale(nn.Module):
    def __init__(self, dim: int, init: float) -> None:
        super().__init__()
        self.gamma = nn.Parameter(torch.full((dim,), init))

    def forward(self, x: Tensor) -> Tensor:
        return x * self.gamma


class Mlp(nn.Module):
    def __init__(self, dim: int, hidden: int) -> None:
        super().__init__()
        self.fc1 = nn.Linear(dim, hidden)
        self.act = nn.GELU()
        self.fc2 = nn.Linear(hidden, dim)

    def forward(self, x: Tensor) -> Tensor:
        return self.fc2(self.act(self.fc1(x)))


class Block(nn.Module):
    """Pre-norm transformer block. `pre_attn` / `post_attn` are the two adapter slots: callables on the full
    `(N, L, D)` token tensor applied to the attention input (after `norm1`) and to the attention output."""

    def __init__(self, cfg: BackboneConfig) -> None:
        super().__init__()
        dim = cfg.embed_dim
        self.norm1 = nn.LayerNorm(dim, eps=cfg.layernorm_eps)
        self.attn = Attention(dim, cfg.num_heads)
        self.ls1 = LayerScale(dim, cfg.layerscale_init)
        self.norm2 = nn.LayerNorm(dim, eps=cfg.layernorm_eps)
        self.mlp = Mlp(dim, int(dim * cfg.mlp_ratio))
        self.ls2 = LayerScale(dim, cfg.layerscale_init)

    def forward(self, x: Tensor, rope: Rope, pre_attn: TokenHook = _identity,
                post_attn: TokenHook = _identity, keep: Tensor | None = None) -> Tensor:
        """`x (N, L, D)` -> `(N, L, D)`, or `(N', L, D)`: only the rows `keep (N',)` indexes, which are cut as soon
        as the filled adapter slot has seen every row (attention and MLP are per row)."""
        h = pre_attn(self.norm1(x))
        if keep is not None and post_attn is _identity:  # nothing after attention needs the other rows
            x, h, keep = x[keep], h[keep], None
        h = post_attn(self.attn(h, rope))
        if keep is not None:
            x, h = x[keep], h[keep]
        x = x + self.ls1(h)
        return x + self.ls2(self.mlp(self.norm2(x)))


class PatchEmbed(nn.Module):
    def __init__(self, patch_size: int, dim: int) -> None:
        super().__init__()
        self.proj = nn.Conv2d(3, dim, kernel_size=patch_size, stride=patch_size)

    def forward(self, x: Tensor) -> Tensor:
        """`(N, 3, H, W)` -> `(N, Hp * Wp, D)`, row-major."""
        return self.proj(x).flatten(2).transpose(1, 2)


class DinoV3ViT(nn.Module):
    """The DINOv3 ViT; `blocks` are run by the caller (`TalonModel`) so adapters can be wired in between."""

    def __init__(self, cfg: BackboneConfig) -> None:
        super().__init__()
        dim = cfg.embed_dim
        self.patch_size = cfg.patch_size
        self.n_prefix = 1 + cfg.n_storage_tokens
        self.layerscale_init = cfg.layerscale_init
        self.cls_token = nn.Parameter(torch.zeros(1, 1, dim))
        self.storage_tokens = nn.Parameter(torch.zeros(1, cfg.n_storage_tokens, dim))
        self.mask_token = nn.Parameter(torch.zeros(1, dim))  # unused at inference; kept for the strict key match
        self.patch_embed = PatchEmbed(cfg.patch_size, dim)
        self.rope_embed = RopePositionEmbedding(dim // cfg.num_heads, cfg.rope_base)
        self.blocks = nn.ModuleList(Block(cfg) for _ in range(cfg.depth))
        self.norm = nn.LayerNorm(dim, eps=cfg.layernorm_eps)
        self.register_buffer("pixel_mean", torch.tensor(IMAGENET_MEAN).view(1, 3, 1, 1), persistent=False)
        self.register_buffer("pixel_std", torch.tensor(IMAGENET_STD).view(1, 3, 1, 1), persistent=False)

    @torch.no_grad()
    def reset_parameters(self, seed: int = 0) -> None:
        """Random initialisation (truncated normal 0.02, zero biases, LayerScale at its init), reproducible from
        `seed` without touching the global RNG."""
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(seed)
            for module in self.modules():
                if isinstance(module, (nn.Linear, nn.Conv2d)):
                    nn.init.trunc_normal_(module.weight, std=INIT_STD)
                    nn.init.zeros_(module.bias)
                elif isinstance(module, nn.LayerNorm):
                    nn.init.ones_(module.weight)
                    nn.init.zeros_(module.bias)
                elif isinstance(module, LayerScale):
                    nn.init.constant_(module.gamma, self.layerscale_init)
            nn.init.normal_(self.cls_token, std=INIT_STD)
            nn.init.normal_(self.storage_tokens, std=INIT_STD)
            nn.init.zeros_(self.mask_token)

    def embed(self, images: Tensor) -> tuple[Tensor, Rope, tuple[int, int]]:
        """`images (N, 3, H, W)` RGB in [0, 1], `H, W` multiples of the patch size -> tokens
        `(N, n_prefix + Hp * Wp, D)`, the RoPE tables and the grid `(Hp, Wp)`."""
        if images.ndim != 4 or images.shape[1] != 3:
            raise ValueError(f"backbone input: expected (N, 3, H, W) RGB images, got shape {tuple(images.shape)}")
        height, width = images.shape[-2:]
        if height % self.patch_size or width % self.patch_size:
            raise ValueError(f"backbone input: image size {height}x{width} is not a multiple of the patch size "
                             f"{self.patch_size}")
        x = (images - self.pixel_mean) / self.pixel_std
        patches = self.patch_embed(x)
        n = patches.shape[0]
        tokens = torch.cat([self.cls_token.expand(n, -1, -1).to(patches.dtype),
                            self.storage_tokens.expand(n, -1, -1).to(patches.dtype), patches], dim=1)
        grid = (height // self.patch_size, width // self.patch_size)
        return tokens, self.rope_embed(*grid), grid

    def forward(self, images: Tensor) -> Tensor:
        """`images (N, 3, H, W)` in [0, 1] -> final normalised tokens `(N, n_prefix + P, D)` (no adapters)."""
        x, rope, _ = self.embed(images)
        for block in self.blocks:
            x = block(x, rope)
        return self.norm(x)

    def token_grid(self, frames: int, grid: tuple[int, int]) -> TokenGrid:
        return TokenGrid(frames=frames, height=grid[0], width=grid[1], n_prefix=self.n_prefix)


def build_backbone(cfg: BackboneConfig, seed: int = 0) -> DinoV3ViT:
    """A randomly initialised (`seed`) backbone of the configured size; weights are loaded separately."""
    backbone = DinoV3ViT(cfg)
    backbone.reset_parameters(seed)
    return backbone
