"""The DINOv3 backbone: equality with transformers' implementation, strict loading, freezing."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

from talon.config.schema import BackboneConfig
from talon.model.backbone import IMAGENET_MEAN, IMAGENET_STD, build_backbone
from talon.model.weights import WeightsError, load_backbone_weights, weights_sha256

CFG = BackboneConfig(name="tiny", embed_dim=64, depth=3, num_heads=2, layerscale_init=1.0)


def _hf_model(tmp_path: Path) -> tuple[torch.nn.Module, Path]:
    """A tiny random `DINOv3ViTModel` with every parameter perturbed, saved with `save_pretrained`."""
    import transformers  # a dev dependency: the equivalence must run, never be skipped
    config = transformers.DINOv3ViTConfig(
        hidden_size=CFG.embed_dim, intermediate_size=4 * CFG.embed_dim, num_hidden_layers=CFG.depth,
        num_attention_heads=CFG.num_heads, num_register_tokens=CFG.n_storage_tokens, patch_size=16,
        image_size=64, layerscale_value=1.0, rope_theta=100.0, pos_embed_rescale=None)
    torch.manual_seed(0)
    model = transformers.DINOv3ViTModel(config).eval()
    with torch.no_grad():
        for name, p in model.named_parameters():
            p.copy_((1.0 if "norm" in name and name.endswith("weight") else 0.0) + 0.2 * torch.randn_like(p))
    model.save_pretrained(tmp_path)
    return model, tmp_path


def test_patch_tokens_match_transformers_dinov3(tmp_path: Path) -> None:
    hf, folder = _hf_model(tmp_path)
    ours = build_backbone(CFG)
    load_backbone_weights(ours, folder, CFG)
    torch.manual_seed(1)
    images = torch.rand(2, 3, 48, 80)  # non-square grid 3 x 5: RoPE's y and x must not be swapped
    mean, std = torch.tensor(IMAGENET_MEAN).view(1, 3, 1, 1), torch.tensor(IMAGENET_STD).view(1, 3, 1, 1)
    with torch.no_grad():
        ref = hf(pixel_values=(images - mean) / std).last_hidden_state
        got = ours(images)
    assert got.shape == ref.shape == (2, 5 + 15, CFG.embed_dim)
    assert ref[:, 5:].abs().mean() > 0.1  # the comparison is not between near-zero tensors
    assert (got[:, 5:] - ref[:, 5:]).abs().max() <= 1e-4
    assert (got[:, :5] - ref[:, :5]).abs().max() <= 1e-4


def test_hf_folder_with_wrong_width_is_rejected(tmp_path: Path) -> None:
    _, folder = _hf_model(tmp_path)
    wrong = BackboneConfig(name="tiny", embed_dim=32, depth=3, num_heads=2)
    with pytest.raises(WeightsError, match="hidden_size=64"):
        load_backbone_weights(build_backbone(wrong), folder, wrong)


def test_official_pth_round_trip_and_periods_from_file(tmp_path: Path) -> None:
    source = build_backbone(CFG, seed=3)
    state = source.state_dict()
    assert set(state) >= {"cls_token", "storage_tokens", "mask_token", "patch_embed.proj.weight",
                          "rope_embed.periods", "blocks.0.attn.qkv.bias_mask", "blocks.2.ls2.gamma", "norm.bias"}
    # Official files store periods rounded to bf16; they must be taken from the file, not recomputed.
    state["rope_embed.periods"] = state["rope_embed.periods"].to(torch.bfloat16).float()
    path = tmp_path / "dinov3_tiny.pth"
    torch.save(state, path)
    loaded = build_backbone(CFG, seed=4)
    images = torch.rand(1, 3, 32, 32)
    assert not torch.equal(loaded(images), source(images))
    load_backbone_weights(loaded, path, CFG)
    assert torch.equal(loaded.rope_embed.periods, state["rope_embed.periods"])
    assert not torch.equal(loaded.rope_embed.periods, source.rope_embed.periods)
    source.rope_embed.periods.copy_(state["rope_embed.periods"])
    assert torch.equal(loaded(images), source(images))
    assert len(weights_sha256(path)) == 64


def test_strict_loading_names_missing_unexpected_and_misshaped_keys(tmp_path: Path) -> None:
    state = build_backbone(CFG).state_dict()
    del state["blocks.1.ls1.gamma"]
    state["head.weight"] = torch.zeros(3)
    state["norm.weight"] = torch.ones(7)
    path = tmp_path / "broken.pth"
    torch.save(state, path)
    with pytest.raises(WeightsError) as err:
        load_backbone_weights(build_backbone(CFG), path, CFG)
    message = str(err.value)
    assert "blocks.1.ls1.gamma" in message and "head.weight" in message
    assert "size mismatch for norm.weight: copying a param with shape torch.Size([7])" in message
    assert str(path) in message


def test_missing_weights_file_is_named(tmp_path: Path) -> None:
    with pytest.raises(WeightsError, match="nothing is downloaded"):
        load_backbone_weights(build_backbone(CFG), tmp_path / "absent.pth", CFG)


def test_random_init_is_finite_masks_k_bias_and_is_seeded() -> None:
    a, b = build_backbone(CFG, seed=0), build_backbone(CFG, seed=0)
    assert torch.equal(a.blocks[0].attn.qkv.weight, b.blocks[0].attn.qkv.weight)
    mask = a.blocks[0].attn.qkv.bias_mask
    assert torch.equal(mask, torch.cat([torch.ones(64), torch.zeros(64), torch.ones(64)]))
    images = torch.rand(2, 3, 32, 64)
    with torch.no_grad():
        a.blocks[0].attn.qkv.bias[64:128] = torch.randn(64)  # masked: must not change anything
        assert torch.isfinite(a(images)).all()
        assert torch.equal(a(images), b(images))
        a.blocks[0].attn.qkv.bias_mask.fill_(1.0)  # with RoPE a k bias would matter, so the mask is doing work
        assert (a(images) - b(images)).abs().max() > 1e-3


def test_input_size_must_be_a_multiple_of_the_patch() -> None:
    with pytest.raises(ValueError, match="40x32 is not a multiple of the patch size 16"):
        build_backbone(CFG)(torch.rand(1, 3, 40, 32))
