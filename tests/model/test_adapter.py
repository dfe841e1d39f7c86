"""The spatiotemporal adapter: residual on patch tokens only, factorised space-time mixing, placement table."""

from __future__ import annotations

import pytest
import torch

from talon.config.schema import AdapterConfig, BackboneConfig, load_config
from talon.config.settings import ConfigError
from talon.model.adapter import WIRING, SpatioTemporalAdapter, adapted_blocks
from talon.model.backbone import Block, RopePositionEmbedding
from talon.model.tokens import TokenGrid


def test_adapter_changes_patch_tokens_only_and_mixes_neighbouring_frames() -> None:
    torch.manual_seed(0)
    adapter = SpatioTemporalAdapter(dim=16, bottleneck=4, temporal_kernel=3, dropout=0.0, alpha_init=1e-3)
    assert float(adapter.alpha.detach()) == pytest.approx(1e-3)
    grid = TokenGrid(frames=4, height=3, width=3, n_prefix=5)
    x = torch.randn(2 * 4, 5 + 9, 16)  # (B * T, n_prefix + P, D)
    y = adapter(x, grid)
    assert y.shape == x.shape
    assert torch.equal(y[:, :5], x[:, :5])
    assert 0 < (y[:, 5:] - x[:, 5:]).abs().max() < 1e-2  # alpha = 1e-3 keeps it close to identity
    changed = x.clone()
    changed[0, 5 + 4] += 10.0  # clip 0, frame 0, centre patch
    delta = (adapter(changed, grid) - y).abs().amax(dim=-1)  # (B * T, L)
    assert delta[1, 5 + 4] > 0  # temporal 3x1x1 branch: frame 1, same patch
    assert delta[0, 5 + 0] > 0  # spatial 1x3x3 branch: frame 0, neighbouring patch
    assert delta[1, 5 + 0] == 0  # no diagonal (3x3x3) coupling: the branches are factorised
    assert delta[2:].max() == 0  # frame 2 is out of reach; clip 1 (rows 4-7) is a separate clip


@pytest.mark.parametrize(("placement", "depth", "want"), [
    ("pre_mhsa", 2, [10, 11]), ("post_mhsa", 8, list(range(4, 12))), ("pre_mhsa", 12, list(range(12))),
    ("none", 8, []),
])
def test_adapted_blocks_are_the_last_depth(placement: str, depth: int, want: list[int]) -> None:
    assert adapted_blocks(BackboneConfig(), AdapterConfig(placement=placement, depth=depth)) == want


@pytest.mark.parametrize(("depth", "message"), [
    (0, r"<overrides>: model\.adapter\.depth: input should be greater than or equal to 1"),
    (13, r"<overrides>: model\.adapter\.depth: 13 adapters do not fit in 12 backbone blocks"),
])
def test_adapter_depth_must_fit_the_backbone(depth: int, message: str) -> None:
    with pytest.raises(ConfigError, match=message):
        load_config(None, {"model.adapter.depth": depth})


def test_a_baseline_without_adapters_ignores_the_adapter_depth() -> None:
    assert load_config(None, {"model.adapter.depth": 13, "model.adapter.placement": "none"}).model.adapter.depth == 13


@pytest.mark.parametrize("placement", ["pre_mhsa", "post_mhsa"])
def test_placement_puts_the_hook_before_or_after_attention(placement: str) -> None:
    """pre_mhsa: attention's input is the adapted `norm1(x)`; post_mhsa: attention sees plain `norm1(x)` and its
    output is adapted before the residual add."""
    torch.manual_seed(0)
    cfg = BackboneConfig(name="tiny", embed_dim=16, depth=1, num_heads=2)
    block = Block(cfg)
    seen: dict[str, torch.Tensor] = {}
    block.attn.register_forward_hook(lambda mod, args, out: seen.update(inp=args[0], out=out))
    x = torch.randn(2, 7, 16)
    rope = RopePositionEmbedding(8, cfg.rope_base)(1, 2)
    bump = torch.full((16,), 0.5)
    y = block(x, rope, **{WIRING[placement]: lambda t: t + bump})
    plain = block.norm1(x)
    if placement == "pre_mhsa":
        torch.testing.assert_close(seen["inp"], plain + bump)
    else:
        torch.testing.assert_close(seen["inp"], plain)
        expected = x + block.ls1(seen["out"] + bump)
        torch.testing.assert_close(y, expected + block.ls2(block.mlp(block.norm2(expected))))
    assert WIRING["none"] is None
