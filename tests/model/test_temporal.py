"""The temporal convolution under bf16 autocast gives the weight gradient of its closed form (oneDNN's bf16
`Conv3d` got it wrong for clips shorter than the kernel: `talon.model.temporal`)."""

from __future__ import annotations

import pytest
import torch
import torch.nn.functional as F

from talon.model.temporal import TemporalConv


def closed_form_weight_grad(x: torch.Tensor, g: torch.Tensor, kernel: int, groups: int) -> torch.Tensor:
    """dL/dW[o, i, j] = sum over b, t, h, w of g[b, o, t] * x[b, group(o) * C/groups + i, t + j - kernel // 2],
    zero outside the clip; in float64. `x, g (B, C, T, H, W)` -> `(C, C / groups, kernel, 1, 1)`."""
    channels, frames, per = x.shape[1], x.shape[2], x.shape[1] // groups
    pad = kernel // 2
    padded = F.pad(x.double(), (0, 0, 0, 0, pad, pad))  # (B, C, T + 2 pad, H, W)
    out = torch.zeros(channels, per, kernel, dtype=torch.float64)
    for o in range(channels):
        first = o // per * per
        for j in range(kernel):
            shifted = padded[:, first:first + per, j:j + frames]  # (B, per, T, H, W): x at t + j - pad
            out[o, :, j] = torch.einsum("bthw,bithw->i", g[:, o].double(), shifted)
    return out[..., None, None]


@pytest.mark.parametrize("groups", [1, 16])
@pytest.mark.parametrize(("kernel", "frames"), [(3, 1), (3, 2), (3, 4), (5, 2), (5, 3)])
def test_bf16_autocast_gives_the_closed_form_weight_gradient(kernel: int, frames: int, groups: int) -> None:
    torch.manual_seed(0)
    conv = TemporalConv(16, kernel, groups=groups)
    x, g = torch.randn(2, 16, frames, 4, 4), torch.randn(2, 16, frames, 4, 4)
    with torch.autocast("cpu", dtype=torch.bfloat16):
        out = conv(x)
    assert out.dtype == torch.float32
    out.backward(g)
    want = closed_form_weight_grad(x, g, kernel, groups)
    assert torch.allclose(conv.weight.grad.double(), want, rtol=1e-4, atol=1e-4)
    assert torch.allclose(conv.bias.grad.double(), g.double().sum(dim=(0, 2, 3, 4)), rtol=1e-4, atol=1e-4)
