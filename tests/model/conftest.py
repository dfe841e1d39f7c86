"""Tiny model configurations shared by the model tests (random weights, small inputs)."""

from __future__ import annotations

from collections.abc import Callable

import pytest

from talon.config.schema import AdapterConfig, BackboneConfig, DecoderConfig, ModelConfig

# LayerScale 1 (not 1e-5) so that every random block visibly changes the tokens.
TINY_BACKBONE = BackboneConfig(name="tiny", embed_dim=32, depth=3, num_heads=2, layerscale_init=1.0)


def _tiny_model_config(placement: str = "pre_mhsa", depth: int = 2, **backbone: object) -> ModelConfig:
    return ModelConfig(backbone=TINY_BACKBONE.model_copy(update=backbone),
                       adapter=AdapterConfig(placement=placement, depth=depth, bottleneck=8, dropout=0.0),
                       decoder=DecoderConfig(channels=8))


@pytest.fixture
def make_cfg() -> Callable[..., ModelConfig]:
    """`make_cfg(placement='pre_mhsa', depth=2, **backbone_overrides)`: a 3-block, 32-wide model config."""
    return _tiny_model_config
