"""Can the target's half turn be told from a crop? Non-linear probes of the one cue every trained row lacks
(issue 12): the embedded target looks alike under a half turn about its boom (z), which flips the camera's
side in the body x-y plane, `(v_x, v_y) -> (-v_x, -v_y)` with `v = -R^T t / |t|` (`feature_probe.camera_sides`).

Each probe regresses the unit direction of `(v_x, v_y)` from a ground-truth crop (the CPU preset's crop, as
`feature_probe.load_split` cuts it) and is scored on the frames where that direction is clear
(`|(v_x, v_y)| > SIDE_MARGIN`) by the share whose prediction lies within 90 deg of it: the share of frames on
the right side of the half turn. 0.5 is chance. Every probe trains on the train split with Adam, keeps its
epoch with the best val share, and reports test:

- `tokens`: attention pooling over a frozen backbone's final patch tokens (one learned query), then an MLP:
  is the cue in the frozen tokens, read with more capacity than `feature_probe`'s linear side probe?
- `pixels`: a small CNN trained from scratch on the crops: is the cue learnable from this many frames at all?

    python research/half_turn_probe.py              # the embedded demo data (made under work/ if absent)
    python research/half_turn_probe.py --data DIR --weights random builtin:standin other.pth
    python research/half_turn_probe.py --smoke-test # a small generated dataset, 2 epochs
"""

from __future__ import annotations

import time
from collections.abc import Callable
from functools import partial
from pathlib import Path

import numpy as np
import torch
from feature_probe import SIDE_MARGIN, SPLITS, Split, camera_sides, probe_arguments, probe_data, token_features
from torch import nn

from talon.config.schema import load_config
from talon.model.backbone import build_backbone
from talon.model.weights import load_backbone_weights

EPOCHS, BATCH, LR, WEIGHT_DECAY = 60, 64, 1e-3, 1e-2
HIDDEN = 64  # the token probe's MLP width and the CNN's widest layer


def side_targets(split: Split) -> tuple[np.ndarray, np.ndarray]:
    """The unit direction of the camera's side in the body x-y plane `(N, 2)` and whether it is clear `(N,)`."""
    xy = camera_sides(split)[:, :2]
    norm = np.linalg.norm(xy, axis=1, keepdims=True)
    return (xy / np.maximum(norm, 1e-9)).astype(np.float32), norm[:, 0] > SIDE_MARGIN


def right_side(pred: torch.Tensor, target: np.ndarray, clear: np.ndarray) -> float:
    """The share of clear frames whose predicted direction `pred (N, 2)` is within 90 deg of `target (N, 2)`."""
    dots = (pred.detach().numpy() * target).sum(1)
    return float((dots[clear] > 0).mean())


class TokenProbe(nn.Module):
    """Frozen tokens `(N, P, D)` -> `(N, 2)`: one learned query attends over the tokens (with learned position
    embeddings), an MLP reads the pooled token."""

    def __init__(self, tokens: int, dim: int) -> None:
        super().__init__()
        self.norm = nn.LayerNorm(dim)
        self.pos = nn.Parameter(torch.zeros(tokens, dim))
        self.query = nn.Parameter(torch.randn(dim) / dim**0.5)
        self.mlp = nn.Sequential(nn.Linear(dim, HIDDEN), nn.GELU(), nn.Linear(HIDDEN, 2))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = self.norm(x) + self.pos  # (N, P, D)
        weights = torch.softmax(x @ self.query / x.shape[-1] ** 0.5, dim=1)  # (N, P)
        return self.mlp((weights[..., None] * x).sum(1))  # (N, 2)


class PixelProbe(nn.Module):
    """Crops `(N, 3, S, S)` in [0, 1] -> `(N, 2)`: four stride-2 conv blocks, global average and max pooling."""

    def __init__(self) -> None:
        super().__init__()
        widths = (3, 16, 32, 48, HIDDEN)
        self.convs = nn.Sequential(*(nn.Sequential(nn.Conv2d(a, b, 3, stride=2, padding=1), nn.BatchNorm2d(b),
                                                   nn.GELU()) for a, b in zip(widths, widths[1:], strict=False)))
        self.head = nn.Linear(2 * HIDDEN, 2)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = self.convs(x)  # (N, C, S / 16, S / 16)
        return self.head(torch.cat([x.mean((2, 3)), x.amax((2, 3))], dim=1))


def fit_probe(make: Callable[[], nn.Module], inputs: dict[str, torch.Tensor], targets: dict[str, np.ndarray],
              clear: dict[str, np.ndarray], epochs: int, seed: int = 0) -> tuple[float, float, int]:
    """A probe `make()` builds with torch seeded by `seed`, fitted by AdamW on `1 - cos(pred, target)` over the
    train split's clear frames; the epoch with the best val share -> (its train share, its test share, the
    epoch)."""
    torch.manual_seed(seed)
    model = make()
    opt = torch.optim.AdamW(model.parameters(), lr=LR, weight_decay=WEIGHT_DECAY)
    rows = np.flatnonzero(clear["train"])
    y = torch.from_numpy(targets["train"])
    best = (-1.0, 0.0, 0.0, -1)
    order = np.random.default_rng(seed)
    for epoch in range(epochs):
        model.train()
        shuffled = order.permutation(rows)
        for start in range(0, len(rows), BATCH):
            batch = torch.from_numpy(shuffled[start:start + BATCH])
            loss = 1.0 - nn.functional.cosine_similarity(model(inputs["train"][batch]), y[batch]).mean()
            opt.zero_grad()
            loss.backward()
            opt.step()
        model.eval()
        with torch.no_grad():
            shares = {s: right_side(model(inputs[s]), targets[s], clear[s]) for s in SPLITS}
        if shares["val"] > best[0]:
            best = (shares["val"], shares["train"], shares["test"], epoch)
    return best[1], best[2], best[3]


def main() -> None:
    parser = probe_arguments(__doc__, ("random", "builtin:standin"))
    parser.add_argument("--probes", nargs="+", choices=("pixels", "tokens"), default=["pixels", "tokens"])
    parser.add_argument("--seeds", type=int, default=1, help="fit each probe this many times (seeds 0, 1, ...)")
    args = parser.parse_args()
    cfg = load_config(args.config, args.overrides)
    epochs = 2 if args.smoke_test else EPOCHS
    data, _, splits = probe_data(args, cfg.data.image_size, cfg.data.crop_margin)
    targets, clear = {}, {}
    for s in SPLITS:
        targets[s], clear[s] = side_targets(splits[s])
    counts = ", ".join(f"{s} {int(clear[s].sum())} of {len(clear[s])}" for s in SPLITS)
    print(f"half-turn probes on {data}: clear frames {counts}; {cfg.data.image_size}-px gt crops; torch "
          f"{torch.__version__}, {torch.get_num_threads()} threads; {epochs} epochs; the share of clear frames on "
          "the right side of the half turn (0.5 is chance)")
    print(f"{'probe':<8} {'input':<28} {'seed':>4} {'train':>6} {'test':>6} {'epoch':>6} {'fit s':>6}")

    def report(probe: str, name: str, make: Callable[[], nn.Module], inputs: dict[str, torch.Tensor]) -> None:
        tests = []
        for seed in range(args.seeds):
            start = time.perf_counter()
            train, test, epoch = fit_probe(make, inputs, targets, clear, epochs, seed)
            tests.append(test)
            print(f"{probe:<8} {name:<28} {seed:4d} {train:6.2f} {test:6.2f} {epoch:6d} "
                  f"{time.perf_counter() - start:6.1f}", flush=True)
        if args.seeds > 1:
            print(f"{probe:<8} {name:<28} mean {'':>6} {np.mean(tests):6.2f}   (test from {min(tests):.2f} to "
                  f"{max(tests):.2f})", flush=True)

    if "pixels" in args.probes:
        pixels = {s: torch.from_numpy(splits[s].crops).permute(0, 3, 1, 2).float() / 255.0 for s in SPLITS}
        report("pixels", "(CNN from scratch)", PixelProbe, pixels)
    for weights in args.weights if "tokens" in args.probes else ():
        backbone = build_backbone(cfg.model.backbone).eval()
        if weights != "random":
            load_backbone_weights(backbone, weights, cfg.model.backbone)
        tokens = {s: torch.from_numpy(token_features(backbone, splits[s].crops)) for s in SPLITS}
        report("tokens", Path(weights).name, partial(TokenProbe, *tokens["train"].shape[1:]), tokens)


if __name__ == "__main__":
    main()
