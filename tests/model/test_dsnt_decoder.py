"""DSNT read-out conventions and the temporal decoder."""

from __future__ import annotations

import pytest
import torch

from talon.config.schema import DecoderConfig
from talon.model.decoder import HeatmapDecoder
from talon.model.dsnt import dsnt, mass_near, peak_expectation
from talon.model.losses import gaussian_heatmaps


def test_one_hot_heatmap_reads_that_pixels_centre() -> None:
    logits = torch.full((1, 1, 8, 16), -torch.inf)
    logits[0, 0, 2, 5] = 0.0
    probs, coords = dsnt(logits)
    assert float(probs[0, 0, 2, 5]) == 1.0
    assert coords[0, 0].tolist() == pytest.approx([(2 * 5 + 1) / 16 - 1, (2 * 2 + 1) / 8 - 1])


def test_dsnt_is_float32_under_bf16_autocast_and_inverts_gaussian_targets() -> None:
    target = torch.tensor([[[0.123, -0.456], [-0.3, 0.05]]])
    logits = torch.log(gaussian_heatmaps(target, 64, 64, sigma_px=2.0, sharpen=1.5))
    with torch.autocast("cpu", dtype=torch.bfloat16):
        probs, coords = dsnt(logits.to(torch.bfloat16) * 1.0)
    assert probs.dtype == coords.dtype == torch.float32
    _, exact = dsnt(logits)
    assert (exact - target).abs().max() < 1e-5
    assert (coords - target).abs().max() < 2e-2  # bf16 logits, fp32 read-out


def test_mass_near_is_the_probability_within_the_radius() -> None:
    logits = torch.full((1, 8, 8), -torch.inf)
    logits[0, 3, 3] = logits[0, 3, 7] = 0.0  # two equal peaks 4 pixels apart
    probs, _ = dsnt(logits)
    at_first_peak = torch.tensor([[(2 * 3 + 1) / 8 - 1, (2 * 3 + 1) / 8 - 1]])
    assert float(mass_near(probs, at_first_peak, radius_px=3.0)) == pytest.approx(0.5)
    assert float(mass_near(probs, at_first_peak, radius_px=4.0)) == pytest.approx(1.0)


def _centre(u: float, size: int) -> float:
    """The DSNT coordinate of pixel position `u` (a pixel index, or a point between pixels) on an axis `size` long."""
    return (2 * u + 1) / size - 1


def test_the_peak_read_out_takes_the_stronger_of_two_modes_where_the_expectation_falls_between() -> None:
    probs = torch.zeros(1, 32, 32)
    probs[0, 4, 4:6] = 0.3  # the strong mode: two pixels, (x, y) = (4, 4) and (5, 4), centre x = 4.5
    probs[0, 24, 20:22] = 0.2  # the weak one, 16 pixels right and 20 down
    _, coords = dsnt(probs.log())
    assert float(coords[0, 0]) == pytest.approx(0.6 * _centre(4.5, 32) + 0.4 * _centre(20.5, 32))  # between
    peak = peak_expectation(probs)
    assert peak[0].tolist() == pytest.approx([_centre(4.5, 32), _centre(4, 32)])
    assert float(mass_near(probs, peak)) == pytest.approx(0.6)  # the confidence is that mode's mass


def test_the_peak_read_out_of_a_single_mode_is_its_expectation_and_float32_under_bf16() -> None:
    target = torch.tensor([[[0.123, -0.456], [-0.3, 0.05]]])
    probs = gaussian_heatmaps(target, 64, 64, sigma_px=1.0)  # almost all its mass within 3 pixels
    with torch.autocast("cpu", dtype=torch.bfloat16):
        peak = peak_expectation(probs.to(torch.bfloat16))
    assert peak.dtype == torch.float32 and peak.shape == (1, 2, 2)
    assert (peak - target).abs().max() < 2e-3  # one 64-px map pixel is 2 / 64 = 0.031


def test_decoder_shapes_gate_init_and_temporal_mixing() -> None:
    torch.manual_seed(0)
    decoder = HeatmapDecoder(dim=16, num_keypoints=3, cfg=DecoderConfig(channels=8, temporal_kernel=3)).eval()
    assert float(decoder.temporal.gamma.detach()) == 0.0
    tokens = torch.randn(2, 4, 2 * 3, 16)
    logits = decoder(tokens, (2, 3))
    assert logits.shape == (2, 4, 3, 16, 24)
    changed = tokens.clone()
    changed[:, 0] += 1.0
    delta = (decoder(changed, (2, 3)) - logits).abs().amax(dim=(0, 2, 3, 4))  # per frame
    assert delta[1] > 0  # frame 1 sees frame 0 through the (3, 1, 1) temporal refinement
    assert delta[2] == 0 and delta[3] == 0  # beyond the kernel's reach
    assert torch.allclose(decoder(tokens[1:], (2, 3)), logits[1:], atol=1e-6)  # clips never mix


def test_the_temporal_depthwise_convolution_computes_in_fp32_under_bf16_autocast() -> None:
    torch.manual_seed(0)
    decoder = HeatmapDecoder(dim=16, num_keypoints=3, cfg=DecoderConfig(channels=8, temporal_kernel=3))
    seen: dict[str, torch.dtype] = {}
    refine = decoder.temporal.refine
    refine.depthwise.register_forward_hook(lambda m, i, o: seen.update(depthwise=o.dtype))
    refine.pointwise.register_forward_hook(lambda m, i, o: seen.update(pointwise=o.dtype))
    tokens = torch.randn(2, 4, 2 * 3, 16)
    with torch.autocast("cpu", dtype=torch.bfloat16):
        logits = decoder(tokens, (2, 3))
    assert seen == {"depthwise": torch.float32, "pointwise": torch.bfloat16}
    logits.float().sum().backward()
    assert refine.depthwise.weight.grad.dtype == torch.float32
    assert torch.isfinite(refine.depthwise.weight.grad).all()
