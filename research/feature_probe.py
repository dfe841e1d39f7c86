"""Linear probes of frozen backbones: how much of the target's keypoint geometry each backbone's frozen patch
tokens carry, in minutes rather than a training run (issue 12's question whether a stand-in beats random init,
and which pretraining objective gives better frozen features).

Every labelled frame of the train, val and test splits is cut around its ground-truth box with the CPU preset's
crop (size and margin) and goes once through the frozen backbone; its final patch tokens `(P, D)` are the
frame's features. Two probes read them:

- `ridge`: one linear map from all tokens, flattened, to the K keypoints' normalised crop coordinates (closed
  form in its dual, `(N, N)`, since P * D exceeds the frame count; the penalty picked on val);
- `heatmap`: what a decoder does with the least capacity: one linear map per token to K logits, a softmax over
  the patches and the expected patch centre (DSNT at patch resolution), fitted by full-batch Adam to a Gaussian
  of one patch around each keypoint; its step count picked on val.

The test split is reported: keypoint error in crop pixels, and the poses PnP recovers from the probe's
keypoints (`talon.model.pose.recover_poses`, the evaluation's own) as median E_R and mean E_P. The train-mean
predictor (the same keypoints on every crop) is the floor every backbone must beat.

A third probe, `side`, asks for the cue that tells a target's look-alike poses apart: the same ridge map, from
all tokens to the direction from the craft to the camera in the body frame, `v = -R^T t / |t|`, read as the
share of test frames whose side of each body axis (the sign of `v_x`, `v_y`, `v_z`, frames with `|v_i|` above
`SIDE_MARGIN`) it gets right; 0.5 is chance. The legacy target's half turn about z flips the signs of `v_x`
and `v_y` (`research/near_symmetries.py`). Its `turn` column is the share of test frames whose predicted `v` is
nearer the true one than the one the pose turned by the keypoints' best-matching turn `R_g` shows (`R_g^T v`,
`talon.geometry.turns.keypoint_margin`; frames where the two lie more than `SIDE_MARGIN` apart): how often a
linear read-out of the frozen tokens tells the true pose from that turn; 0.5 is chance.

    python research/feature_probe.py              # the embedded demo data (made under work/ if absent);
                                                    # random init, the shipped stand-in, the dense stand-in
    python research/feature_probe.py --data DIR --format spades --weights random builtin:standin other.pth
    python research/feature_probe.py --smoke-test # a small generated dataset
"""

from __future__ import annotations

import argparse
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from talon.config.schema import load_config
from talon.data.embedded import DEMO, ensure_synthetic
from talon.data.formats import read_dataset
from talon.data.formats.base import Dataset, read_image_rgb
from talon.data.synthetic import SynthConfig, generate
from talon.geometry.camera import Camera
from talon.geometry.crop import CropTransform, crop_from_bbox, normalize
from talon.geometry.metrics import frame_metrics
from talon.geometry.rotations import quat_to_matrix
from talon.geometry.turns import keypoint_margin
from talon.model.backbone import build_backbone
from talon.model.dsnt import dsnt
from talon.model.losses import heatmap_loss
from talon.model.pose import recover_poses
from talon.model.weights import load_backbone_weights

DEFAULT_WEIGHTS = ("random", "builtin:standin", "builtin:standin-body2")
RIDGE_GRID = (1e-4, 1e-3, 1e-2, 1e-1, 1.0, 10.0)  # times the mean of the kernel's diagonal
HEATMAP_STEPS, HEATMAP_EVERY, HEATMAP_LR = 600, 25, 1e-2
SPLITS = ("train", "val", "test")
SIDE_MARGIN = 0.3  # frames seen nearly edge-on to an axis have no side to tell


@dataclass
class Split:
    """One split's crops `(N, S, S, 3)` uint8, keypoint targets `(N, K, 2)` normalised in each crop, and what
    PnP and the pose errors need per frame."""

    crops: np.ndarray
    targets: np.ndarray
    transforms: list[CropTransform]
    cameras: list[Camera]
    q: np.ndarray
    t: np.ndarray


def load_split(ds: Dataset, size: int, margin: float) -> Split:
    """The ground-truth crops of every frame of `ds` (the evaluation's `--crop gt`)."""
    crops, targets, transforms, cameras, q, t = [], [], [], [], [], []
    for seq in ds.sequences:
        for frame in seq.frames:
            crop = crop_from_bbox(frame.bbox, size, margin)
            crops.append(crop.warp(read_image_rgb(frame.image)))
            targets.append(normalize(crop.forward(frame.keypoints_2d), size))
            transforms.append(crop)
            cameras.append(seq.camera)
            q.append(frame.q)
            t.append(frame.t)
    return Split(np.stack(crops), np.stack(targets), transforms, cameras, np.stack(q), np.stack(t))


@torch.no_grad()
def token_features(backbone: torch.nn.Module, crops: np.ndarray, batch: int = 64) -> np.ndarray:
    """`crops (N, S, S, 3)` uint8 -> the final patch tokens `(N, P, D)` float32, row-major over the patch grid."""
    out = []
    for start in range(0, len(crops), batch):
        x = torch.from_numpy(crops[start:start + batch]).permute(0, 3, 1, 2).float() / 255.0  # (n, 3, S, S)
        out.append(backbone(x)[:, backbone.n_prefix:].numpy())  # (n, P, D): the prefix tokens left out
    return np.concatenate(out)


def ridge(train_x: np.ndarray, train_y: np.ndarray, query_x: list[np.ndarray], scale: float) -> list[np.ndarray]:
    """Ridge regression `y ~ x` fitted on centred `train_x (N, F)`, `train_y (N, M)` in its dual form,
    `alpha = (X X^T + lam I)^-1 Y` with `lam = scale * mean(diag(X X^T))`; predictions for each `(n, F)` query."""
    x_mean, y_mean = train_x.mean(0), train_y.mean(0)
    x = train_x - x_mean
    gram = x @ x.T  # (N, N)
    lam = scale * float(np.mean(np.diag(gram)))
    alpha = np.linalg.solve(gram + lam * np.eye(len(x)), train_y - y_mean)  # (N, M)
    return [(q - x_mean) @ (x.T @ alpha) + y_mean for q in query_x]


def ridge_probe(features: dict[str, np.ndarray], splits: dict[str, Split], size: int) -> dict[str, np.ndarray]:
    """The flattened tokens' ridge map, its penalty picked on val -> train and test keypoints `(N, K, 2)`."""
    flat = {s: f.reshape(len(f), -1).astype(np.float64) for s, f in features.items()}
    k = splits["train"].targets.shape[1]
    y = splits["train"].targets.reshape(len(splits["train"].targets), -1)
    best = None
    for scale in RIDGE_GRID:
        train, val, test = (p.reshape(-1, k, 2) for p in ridge(flat["train"], y, [flat[s] for s in SPLITS], scale))
        err = keypoint_error_px(val, splits["val"].targets, size)
        if best is None or err < best[0]:
            best = (err, {"train": train, "test": test})
    return best[1]


def camera_sides(split: Split) -> np.ndarray:
    """The unit direction from the craft to the camera in the body frame `(N, 3)`: `-R^T t / |t|`."""
    t = split.t / np.linalg.norm(split.t, axis=1, keepdims=True)
    return -np.einsum("nji,nj->ni", quat_to_matrix(split.q), t)


def side_accuracy(pred: np.ndarray, true: np.ndarray) -> np.ndarray:
    """Per body axis `(3,)`, the share of frames with `|true_i| > SIDE_MARGIN` whose sign `pred (N, 3)` has."""
    clear = np.abs(true) > SIDE_MARGIN  # (N, 3)
    right = np.sign(pred) == np.sign(true)
    return np.array([right[clear[:, i], i].mean() if clear[:, i].any() else np.nan for i in range(3)])


def turn_share(pred: np.ndarray, true: np.ndarray, turn: np.ndarray) -> float:
    """The share of frames whose predicted direction `pred (N, 3)` is nearer the true `true (N, 3)` than the one
    the pose turned by `turn (3, 3)` (body frame, `R R_g`) shows, `R_g^T v`, of the frames where the two lie more
    than `SIDE_MARGIN` apart."""
    turned = true @ turn  # (N, 3): the rows (R_g^T v)^T = v^T R_g
    clear = np.linalg.norm(true - turned, axis=1) > SIDE_MARGIN
    nearer = np.linalg.norm(pred - true, axis=1) < np.linalg.norm(pred - turned, axis=1)
    return float(nearer[clear].mean()) if clear.any() else float("nan")


def side_probe(features: dict[str, np.ndarray], splits: dict[str, Split], turn: np.ndarray
               ) -> tuple[np.ndarray, float]:
    """The flattened tokens' ridge map to `camera_sides`, its penalty picked on val -> the test split's
    `side_accuracy` `(3,)` (NaN for an axis no frame is clear of) and `turn_share` against `turn`."""
    flat = {s: f.reshape(len(f), -1).astype(np.float64) for s, f in features.items()}
    sides = {s: camera_sides(splits[s]) for s in SPLITS}
    best = None
    for scale in RIDGE_GRID:
        _, val, test = ridge(flat["train"], sides["train"], [flat[s] for s in SPLITS], scale)
        score = np.nanmean([*side_accuracy(val, sides["val"]), turn_share(val, sides["val"], turn)])
        if best is None or score > best[0]:
            best = (score, side_accuracy(test, sides["test"]), turn_share(test, sides["test"], turn))
    return best[1], best[2]


def patch_heatmaps(head: torch.nn.Linear, tokens: torch.Tensor, grid: tuple[int, int]) -> torch.Tensor:
    """Per-token logits `head(tokens (N, P, D))` as heatmaps over the patch grid `(N, K, Hp, Wp)`."""
    return head(tokens).transpose(1, 2).unflatten(-1, grid)


def heatmap_probe(features: dict[str, np.ndarray], grid: tuple[int, int], splits: dict[str, Split], size: int,
                  steps: int = HEATMAP_STEPS) -> dict[str, np.ndarray]:
    """Per-token linear logits read out by DSNT over the patch grid (`talon.model.dsnt`), fitted on train by
    full-batch Adam to the training heatmap loss with a one-patch Gaussian (`talon.model.losses.heatmap_loss`);
    the step count picked on val (checked every `HEATMAP_EVERY`) -> train and test keypoints `(N, K, 2)`."""
    mean = features["train"].mean(axis=(0, 1))
    std = features["train"].std(axis=(0, 1)) + 1e-6
    tokens = {s: torch.from_numpy((f - mean) / std).float() for s, f in features.items()}  # (N, P, D) standardised
    targets = torch.from_numpy(splits["train"].targets).float()[:, None]  # (N, 1, K, 2): one frame per clip
    visible = torch.ones(targets.shape[:-1])
    generator = torch.Generator().manual_seed(0)
    head = torch.nn.Linear(tokens["train"].shape[-1], targets.shape[2])
    with torch.no_grad():
        head.weight.normal_(0.0, 0.01, generator=generator)
        head.bias.zero_()
    optimizer = torch.optim.Adam(head.parameters(), lr=HEATMAP_LR)
    best = None
    for step in range(1, steps + 1):
        logits = patch_heatmaps(head, tokens["train"], grid)[:, None]  # (N, 1, K, Hp, Wp)
        loss = heatmap_loss(logits, targets, visible, sigma_px=1.0, sharpen=1.0)
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
        if step % HEATMAP_EVERY == 0 or step == steps:
            with torch.no_grad():
                coords = {s: dsnt(patch_heatmaps(head, tokens[s], grid))[1].numpy() for s in SPLITS}
                err = keypoint_error_px(coords["val"], splits["val"].targets, size)
                if best is None or err < best[0]:
                    best = (err, coords)
    return best[1]


def keypoint_error_px(pred: np.ndarray, target: np.ndarray, size: int) -> float:
    """Mean distance in crop pixels between normalised keypoints `(N, K, 2)`."""
    return float(np.linalg.norm(pred - target, axis=-1).mean() * size / 2.0)


def pose_figures(pred: np.ndarray, split: Split, points: np.ndarray) -> tuple[float, float]:
    """Median E_R (deg) and mean E_P of the poses PnP recovers from normalised keypoints `pred (N, K, 2)`; a
    failed PnP counts as the worst pose, as in the evaluation."""
    poses = recover_poses(pred, split.transforms, split.cameras, points)
    errors = frame_metrics(points, split.q, split.t, np.stack([p.q for p in poses]), np.stack([p.t for p in poses]),
                           np.array([p.ok for p in poses]))
    return float(np.median(errors["E_R_deg"])), float(np.mean(errors["E_P"]))


def probe_arguments(description: str, weights: tuple[str, ...]) -> argparse.ArgumentParser:
    """The options every probe of `research/` takes: the data, the preset and its overrides, the backbones
    (default `weights`)."""
    parser = argparse.ArgumentParser(description=description, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--data", type=Path, help="a labelled dataset (default: the embedded demo data)")
    parser.add_argument("--format", default="spades")
    parser.add_argument("--workdir", type=Path, default=Path("work"), help="where the embedded data is made")
    parser.add_argument("--config", default="tiny_cpu", help="the preset whose backbone and crops are probed")
    parser.add_argument("--weights", nargs="+", default=list(weights),
                        help="backbones to probe: 'random', builtin:NAME, or a .pth / Hugging Face folder")
    parser.add_argument("--smoke-test", action="store_true", help="a small generated dataset, for tests")
    parser.add_argument("overrides", nargs="*", help="config overrides (key=value) on the preset, e.g. a wider "
                        "backbone's model.backbone.embed_dim; before --weights, whose list would take them")
    return parser


def probe_data(args: argparse.Namespace, size: int, margin: float) -> tuple[Path, dict[str, Dataset],
                                                                              dict[str, Split]]:
    """The dataset `probe_arguments` named (a small generated one with `--smoke-test`), its splits, and their
    ground-truth crops of `size` px with `margin`."""
    with tempfile.TemporaryDirectory() as tmp:
        if args.smoke_test:
            data = Path(tmp) / "data"
            generate(data, SynthConfig(format="spades", sequences=10, frames=3, width=320, height=180, seed=5))
        else:
            data = args.data or ensure_synthetic(args.workdir, DEMO, fmt=args.format)
        datasets = {s: read_dataset(data, args.format, s) for s in SPLITS}
        return data, datasets, {s: load_split(ds, size, margin) for s, ds in datasets.items()}


def main() -> None:
    args = probe_arguments(__doc__, DEFAULT_WEIGHTS).parse_args()
    cfg = load_config(args.config, args.overrides)
    size, margin = cfg.data.image_size, cfg.data.crop_margin
    steps = 50 if args.smoke_test else HEATMAP_STEPS
    grid = (size // cfg.model.backbone.patch_size,) * 2
    data, datasets, splits = probe_data(args, size, margin)
    points = datasets["train"].keypoints.points
    counts = ", ".join(f"{s} {len(splits[s].targets)}" for s in SPLITS)
    print(f"linear probes of frozen {cfg.model.backbone.embed_dim}-wide, {cfg.model.backbone.depth}-block backbones "
          f"(patch {cfg.model.backbone.patch_size}) on {data}: {counts} frames, {size}-px gt crops; "
          f"torch {torch.__version__}, {torch.get_num_threads()} threads; test split")

    def row(name: str, probe: str, pred: dict[str, np.ndarray], seconds: float) -> str:
        e_r, e_p = pose_figures(pred["test"], splits["test"], points)
        train, test = (keypoint_error_px(pred[s], splits[s].targets, size) for s in ("train", "test"))
        return f"{name:<28} {probe:<8} {train:11.2f} {test:11.2f} {e_r:15.1f} {e_p:9.3f} {seconds:6.1f}"

    print(f"{'backbone':<28} {'probe':<8} {'train kp px':>11} {'test kp px':>11} {'median E_R deg':>15} "
          f"{'mean E_P':>9} {'fit s':>6}")
    mean = splits["train"].targets.mean(0)
    print(row("(none)", "mean", {s: np.broadcast_to(mean, splits[s].targets.shape) for s in ("train", "test")}, 0.0))
    keypoints = datasets["train"].keypoints
    best_turn = keypoint_margin(keypoints.points, keypoints.diameter)
    sides = {}
    for weights in args.weights:
        backbone = build_backbone(cfg.model.backbone).eval()
        if weights != "random":
            load_backbone_weights(backbone, weights, cfg.model.backbone)
        tokens = {s: token_features(backbone, splits[s].crops) for s in SPLITS}
        for probe in ("ridge", "heatmap"):
            start = time.perf_counter()
            pred = (ridge_probe(tokens, splits, size) if probe == "ridge"
                    else heatmap_probe(tokens, grid, splits, size, steps))
            print(row(Path(weights).name, probe, pred, time.perf_counter() - start), flush=True)
        sides[Path(weights).name] = side_probe(tokens, splits, best_turn.R)
    print(f"\nside: the share of test frames whose side of each body axis the camera is on (|v_i| > {SIDE_MARGIN}) "
          "the tokens' ridge map gets right, and (turn) the share nearer the true pose's side than that of the "
          f"keypoints' best-matching turn, {best_turn.angle_deg:.1f} deg about "
          f"({', '.join(f'{a:+.2f}' for a in best_turn.axis)}); 0.5 is chance")
    print(f"{'backbone':<28} {'v_x':>5} {'v_y':>5} {'v_z':>5} {'turn':>5}")
    for name, (accuracy, share) in sides.items():
        print(f"{name:<28} " + " ".join(f"{a:5.2f}" for a in accuracy) + f" {share:5.2f}")


if __name__ == "__main__":
    main()
