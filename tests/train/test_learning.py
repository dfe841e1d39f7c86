"""The training objective can learn: a short training on an easy case (a few clips of real shards, seen again
and again) must lower the keypoint error well below where it started."""

from __future__ import annotations

import numpy as np
import torch

from talon.config.schema import (
    AdapterConfig,
    BackboneConfig,
    DecoderConfig,
    LossConfig,
    ModelConfig,
    OptimConfig,
    TokenLossConfig,
)
from talon.data.clips import ClipLoader, eval_clips
from talon.data.formats import read_dataset
from talon.data.shards import ShardSpec, write_shards
from talon.model import build_model
from talon.model.losses import talon_loss
from talon.train.optim import build_optimizer

SIZE, T = 64, 2


def _pixel_error(coords: torch.Tensor, target: torch.Tensor, visible: torch.Tensor) -> float:
    """Mean distance in crop pixels between DSNT-normalised points (`u = ((c + 1) S - 1) / 2`)."""
    d = ((coords - target) * SIZE / 2).norm(dim=-1)
    return float(d[visible].mean())


def test_a_short_training_on_an_easy_case_lowers_the_keypoint_error(tiny_dataset, tmp_path) -> None:
    out = tmp_path / "shards"
    write_shards(read_dataset(tiny_dataset, "spades", "train"), out, ShardSpec(size=SIZE, margin=0.15), workers=1)
    clips = eval_clips(out, T)[:4]
    batch = ClipLoader(str(out))({k: np.array([c[k] for c in clips], dtype=object) for k in clips[0]})
    clip = torch.from_numpy(batch["image"]).permute(0, 1, 4, 2, 3).float() / 255.0  # (4, T, 3, S, S)
    target = torch.from_numpy(batch["keypoints"])
    visible = torch.from_numpy(batch["visibility"]).bool()
    cfg = ModelConfig(backbone=BackboneConfig(name="tiny", embed_dim=32, depth=2, num_heads=2, trainable=True),
                      adapter=AdapterConfig(placement="none"), decoder=DecoderConfig(channels=16))
    torch.manual_seed(0)
    model = build_model(cfg, target.shape[2]).train()
    loss_cfg = LossConfig(token=TokenLossConfig(enabled=False))
    optimizer = build_optimizer(model, OptimConfig(lr=2e-3, weight_decay=0.0))
    with torch.no_grad():
        before = _pixel_error(model(clip).coords, target, visible)
    for _ in range(200):
        loss = talon_loss(model(clip), target, visible, loss_cfg, 0.0)
        optimizer.zero_grad()
        loss.total.backward()
        optimizer.step()
    with torch.no_grad():
        after = _pixel_error(model.eval()(clip).coords, target, visible)
    print(f"keypoint error {before:.2f} px -> {after:.2f} px")
    assert after < 0.35 * before, (before, after)
    assert after < 4.0, (before, after)
