"""The assembled model over every adapter placement and depth: shapes, gradients, freezing, prefix/suffix."""

from __future__ import annotations

import pytest
import torch

from talon.config.schema import LossConfig
from talon.model import build_model
from talon.model.losses import talon_loss
from talon.model.tokens import fold_time

PLACEMENTS = ["pre_mhsa", "post_mhsa", "none"]
DEPTHS = [1, 2, 3]  # 3: every block of the tiny backbone
B, T, S, K = 2, 3, 32, 4


def _clip_and_labels(seed: int = 0) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    clip = torch.rand(B, T, 3, S, S, generator=g)
    keypoints = torch.rand(B, T, K, 2, generator=g) * 1.6 - 0.8
    visibility = torch.rand(B, T, K, generator=g) > 0.2
    return clip, keypoints, visibility


@pytest.mark.parametrize("depth", DEPTHS)
@pytest.mark.parametrize("placement", PLACEMENTS)
def test_forward_backward_and_freezing(make_cfg, placement: str, depth: int) -> None:
    torch.manual_seed(0)
    model = build_model(make_cfg(placement, depth), K).train()
    n_adapters = 0 if placement == "none" else depth
    assert len(model.adapters) == n_adapters
    assert not model.backbone.training and model.decoder.training
    clip, keypoints, visibility = _clip_and_labels()
    out = model(clip)
    hw = 8 * (S // 16)
    assert out.logits.shape == out.heatmaps.shape == (B, T, K, hw, hw)
    assert out.coords.shape == (B, T, K, 2) and out.confidence.shape == (B, T, K)
    assert len(out.adapter_tokens) == n_adapters
    assert all(t.shape == (B, T, (S // 16) ** 2, 32) for t in out.adapter_tokens)
    assert torch.isfinite(out.logits).all() and torch.isfinite(out.coords).all()
    assert torch.allclose(out.heatmaps.sum((-2, -1)), torch.ones(B, T, K))

    frozen = {k: v.clone() for k, v in model.backbone.state_dict().items()}
    loss = talon_loss(out, keypoints, visibility, LossConfig(), tok_weight=0.3)
    assert (loss.tok > 0) == (n_adapters > 0)
    loss.total.backward()
    trainable = [(n, p) for n, p in model.named_parameters() if p.requires_grad]
    assert trainable and all(n.startswith(("adapters.", "decoder.")) for n, _ in trainable)
    missing = [n for n, p in trainable if p.grad is None or not torch.any(p.grad != 0)]
    assert not missing, f"no gradient for {missing}"
    assert all(p.grad is None for p in model.backbone.parameters())
    torch.optim.AdamW([p for _, p in trainable], lr=1e-2).step()
    assert all(torch.equal(frozen[k], v) for k, v in model.backbone.state_dict().items())


@pytest.mark.parametrize("placement", ["pre_mhsa", "post_mhsa"])
def test_adapters_at_init_barely_change_the_tokens(make_cfg, placement: str) -> None:
    adapted = build_model(make_cfg(placement, 3), K).eval()
    frozen = build_model(make_cfg("none"), K).eval()  # same seed: the same backbone
    clip, _, _ = _clip_and_labels()
    with torch.no_grad():
        got = _final_tokens(adapted, clip)
        want = _final_tokens(frozen, clip)
        assert torch.equal(want, frozen.backbone(fold_time(clip))[:, 5:].unflatten(0, (B, T)))
    rel = (got - want).norm() / want.norm()
    assert 0 < rel < 1e-2
    with torch.no_grad():  # the adapters are wired in: a large alpha changes the tokens a lot
        for adapter in adapted.adapters:
            adapter.alpha.fill_(100.0)
        assert (_final_tokens(adapted, clip) - want).norm() / want.norm() > 5e-2


def _final_tokens(model, clip: torch.Tensor) -> torch.Tensor:
    """The backbone's final normalised tokens with the model's adapters wired in (decoder input)."""
    captured = {}
    handle = model.decoder.register_forward_pre_hook(lambda _m, args: captured.update(x=args[0]))
    model(clip)
    handle.remove()
    return captured["x"]


def test_pre_and_post_placements_are_wired_differently(make_cfg) -> None:
    clip, _, _ = _clip_and_labels()
    outs = {}
    for placement in ("pre_mhsa", "post_mhsa"):
        torch.manual_seed(0)
        model = build_model(make_cfg(placement, 2), K).eval()
        with torch.no_grad():
            for adapter in model.adapters:
                adapter.alpha.fill_(100.0)
            outs[placement] = _final_tokens(model, clip)
    assert (outs["pre_mhsa"] - outs["post_mhsa"]).abs().max() > 1e-2


def test_prefix_then_suffix_equals_forward_and_prefix_has_no_graph(make_cfg) -> None:
    torch.manual_seed(0)
    model = build_model(make_cfg("pre_mhsa", 2), K).eval()
    clip, _, _ = _clip_and_labels()
    tokens = model.prefix(clip)
    assert tokens.shape == (B, T, 5 + 4, 32) and not tokens.requires_grad
    a, b = model(clip), model.suffix(tokens)
    assert torch.equal(a.logits, b.logits)
    assert b.logits.requires_grad
    cached = model.suffix(tokens.to(torch.bfloat16))  # a bf16 token cache
    assert cached.coords.dtype == torch.float32 and (cached.coords - a.coords).abs().max() < 1e-2


@pytest.mark.parametrize("placement", PLACEMENTS)
def test_tail_decodes_the_last_positions_as_the_whole_clip_does(make_cfg, placement: str) -> None:
    torch.manual_seed(0)
    model = build_model(make_cfg(placement, 2), K).eval()
    clip, _, _ = _clip_and_labels()
    tokens = model.prefix(clip)
    with torch.no_grad():
        whole = model.suffix(tokens)
        last = model.suffix(tokens, tail=1)
        two = model.suffix(tokens, tail=2)
        alone = model.suffix(tokens[:, -1:])  # the last frame without its neighbours in the temporal layers
    assert last.logits.shape == (B, 1, K, 16, 16) and last.coords.shape == (B, 1, K, 2)
    assert len(last.adapter_tokens) == len(model.adapters) and all(a.shape[1] == T for a in last.adapter_tokens)
    torch.testing.assert_close(last.logits, whole.logits[:, -1:], atol=1e-5, rtol=0)
    torch.testing.assert_close(last.coords, whole.coords[:, -1:], atol=1e-6, rtol=0)
    torch.testing.assert_close(last.confidence, whole.confidence[:, -1:], atol=1e-6, rtol=0)
    torch.testing.assert_close(two.logits, whole.logits[:, -2:], atol=1e-5, rtol=0)
    # the last frame decoded without its neighbours differs by 10x the tolerance: slicing too early would fail
    assert (alone.logits - whole.logits[:, -1:]).abs().max() > 1e-4
    for tail in (0, T + 1):
        with pytest.raises(ValueError, match=f"tail: {tail} positions of a {T}-frame clip"):
            model.suffix(tokens, tail=tail)


def test_a_wider_decoder_kernel_keeps_all_the_frames_its_tail_reads(make_cfg) -> None:
    torch.manual_seed(0)
    cfg = make_cfg("pre_mhsa", 2)
    model = build_model(cfg.model_copy(update={"decoder": cfg.decoder.model_copy(update={"temporal_kernel": 5})}),
                        K).eval()
    assert model.decoder.reach == 2
    tokens = model.prefix(torch.rand(1, 6, 3, S, S, generator=torch.Generator().manual_seed(1)))
    with torch.no_grad():
        whole, last = model.suffix(tokens), model.suffix(tokens, tail=1)  # the last block keeps 3 of 6 frames
    torch.testing.assert_close(last.logits, whole.logits[:, -1:], atol=1e-5, rtol=0)


def test_non_square_grid_needs_an_explicit_grid(make_cfg) -> None:
    model = build_model(make_cfg(), K).eval()
    clip = torch.rand(1, 2, 3, 32, 48)
    out = model(clip)
    assert out.logits.shape == (1, 2, K, 16, 24)
    with pytest.raises(ValueError, match="square grid"):
        model.suffix(model.prefix(clip))
    assert torch.equal(model.suffix(model.prefix(clip), grid=(2, 3)).logits, out.logits)


def test_bad_clip_shape_is_named(make_cfg) -> None:
    with pytest.raises(ValueError, match=r"clip: expected \(B, T, 3, H, W\)"):
        build_model(make_cfg(), K)(torch.rand(2, 3, 32, 32))


def test_backbone_stays_eval_after_train(make_cfg) -> None:
    model = build_model(make_cfg(), K)
    model.train()
    assert model.training and model.adapters.training
    assert not any(m.training for m in model.backbone.modules())
    assert not any(p.requires_grad for p in model.backbone.parameters())


def test_bf16_autocast_keeps_softmax_and_dsnt_in_fp32(make_cfg) -> None:
    torch.manual_seed(0)
    model = build_model(make_cfg(), K).eval()
    clip, keypoints, visibility = _clip_and_labels()
    ref = model(clip)
    with torch.autocast("cpu", dtype=torch.bfloat16):
        out = model(clip)
        loss = talon_loss(out, keypoints, visibility, LossConfig(), tok_weight=0.3)
    assert out.logits.dtype == torch.bfloat16
    assert out.heatmaps.dtype == out.coords.dtype == loss.total.dtype == torch.float32
    assert (out.coords - ref.coords).abs().max() < 2e-2
    loss.total.backward()
    assert all(p.grad is not None for p in model.decoder.parameters())


def test_trainable_state_dict_round_trip(make_cfg) -> None:
    torch.manual_seed(0)
    a = build_model(make_cfg(), K).eval()
    torch.manual_seed(1)
    b = build_model(make_cfg(), K).eval()
    state = a.trainable_state_dict()
    assert state and all(k.startswith(("adapters.", "decoder.")) for k in state)
    clip, _, _ = _clip_and_labels()
    assert not torch.equal(a(clip).logits, b(clip).logits)
    b.load_trainable_state_dict(state)
    assert torch.equal(a(clip).logits, b(clip).logits)
    broken = dict(state)
    broken.pop("decoder.head.bias")
    broken["decoder.extra"] = torch.zeros(1)
    with pytest.raises(ValueError, match=r"(?s)^ckpt/model\.pt: .*decoder\.head\.bias.*decoder\.extra"):
        b.load_trainable_state_dict(broken, "ckpt/model.pt")
    with pytest.raises(ValueError, match=r"holds weights of the frozen backbone \['backbone\.cls_token'\]"):
        b.load_trainable_state_dict({**state, "backbone.cls_token": torch.zeros(1, 1, 32)})
    assert a.backbone_identity() == {"weights": None, "sha256": None, "random_seed": 0}


def test_backbone_identity_names_the_weights_file(make_cfg, tmp_path) -> None:
    path = tmp_path / "backbone.pth"
    cfg = make_cfg()
    torch.save(build_model(cfg, K).backbone.state_dict(), path)
    model = build_model(cfg.model_copy(update={"backbone": cfg.backbone.model_copy(update={"weights": str(path)})}), K)
    identity = model.backbone_identity()
    assert identity["weights"] == str(path.resolve()) and len(identity["sha256"]) == 64


def _disc(points: torch.Tensor, size: int) -> torch.Tensor:
    """`(..., size, size)`: the pixels of a `size`-wide map whose centres lie within 3 pixels of `points (..., 2)`."""
    grid = (2 * torch.arange(size) + 1) / size - 1
    radius = 3.0 * 2 / size  # 3 map pixels, normalised
    return ((grid[:, None] - points[..., 1, None, None]) ** 2
            + (grid[None, :] - points[..., 0, None, None]) ** 2) <= radius**2


@pytest.mark.parametrize("readout", ["expectation", "peak"])
def test_the_read_out_keypoints_and_confidence_follow_model_decoder_readout(make_cfg, readout: str) -> None:
    torch.manual_seed(0)
    cfg = make_cfg()
    model = build_model(cfg.model_copy(update={"decoder": cfg.decoder.model_copy(update={"readout": readout})}), K)
    out = model.eval()(_clip_and_labels()[0])
    probs = out.heatmaps  # (B, T, K, H, W)
    size = probs.shape[-1]
    if readout == "expectation":
        torch.testing.assert_close(out.keypoints, out.coords, atol=0, rtol=0)
    else:  # the expectation over the 3-pixel disc around each map's most probable pixel
        best = probs.flatten(-2).argmax(-1)
        mode = torch.stack([(2 * (best % size) + 1) / size - 1, (2 * (best // size) + 1) / size - 1], -1)
        near = probs * _disc(mode, size)
        grid = (2 * torch.arange(size) + 1) / size - 1
        want = torch.stack([(near * grid[None, :]).sum((-2, -1)), (near * grid[:, None]).sum((-2, -1))], -1)
        torch.testing.assert_close(out.keypoints, want / near.sum((-2, -1))[..., None])
        assert (out.keypoints - out.coords).abs().max() > 0.1  # a random model's flat maps: far from DSNT's
    assert not out.keypoints.requires_grad
    torch.testing.assert_close(out.confidence, (probs * _disc(out.keypoints, size)).sum((-2, -1)))
