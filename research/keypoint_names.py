"""Does a model find the keypoints, or also tell them apart? Per keypoint, from an evaluation's predictions.

A model can put every keypoint on some corner of the craft and still name the corners wrongly; PnP then gets
the craft's place and size right and its attitude wrong. This reads one `talon evaluate` output folder (its
`predictions.npz` and the labels of the dataset and split its `summary.json` names) and prints, per keypoint,
with distances in units of the frame's box size (the larger side of its ground-truth box):

- `median err`: the median distance from the predicted keypoint to its own true place;
- `near own`: the share of frames where that distance is below `--near`;
- `near any`: the share where some true keypoint (its own or another) is that close;
- `nearest is own`: the share where the nearest true keypoint is its own (1 / K is chance for a model that
  finds keypoints but names them at random).

Occluded keypoints count like visible ones: PnP uses every keypoint.

    python research/keypoint_names.py work/evaluations/champion-test
    python research/keypoint_names.py --smoke-test   # a generated dataset, ground truth with two names swapped
"""

from __future__ import annotations

import json
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from _evaluation_cli import evaluation_folder_main

from talon.data.formats import read_dataset
from talon.data.formats.base import Dataset
from talon.data.synthetic import SynthConfig, generate

NEAR = 0.05  # box sizes


@dataclass(frozen=True)
class NameReport:
    """Per keypoint `(K,)`: median error, near-own, near-any and nearest-is-own shares (see the module)."""

    names: tuple[str, ...]
    median_error: np.ndarray
    near_own: np.ndarray
    near_any: np.ndarray
    nearest_is_own: np.ndarray


def name_report(predicted: np.ndarray, true: np.ndarray, box_size: np.ndarray, names: tuple[str, ...],
                near: float = NEAR) -> NameReport:
    """predicted, true `(F, K, 2)` original pixels; box_size `(F,)` pixels."""
    if predicted.shape != true.shape or predicted.ndim != 3 or len(box_size) != len(true):
        raise ValueError(f"predicted {predicted.shape}, true {true.shape}, box_size {box_size.shape}: expected "
                         "(F, K, 2), (F, K, 2) and (F,)")
    scale = box_size[:, None, None]
    pairwise = np.linalg.norm(predicted[:, :, None] - true[:, None], axis=-1) / scale  # (F, K predicted, K true)
    own = np.diagonal(pairwise, axis1=1, axis2=2)  # (F, K)
    k = np.arange(true.shape[1])
    return NameReport(names=names, median_error=np.median(own, axis=0), near_own=(own < near).mean(axis=0),
                      near_any=(pairwise.min(axis=-1) < near).mean(axis=0),
                      nearest_is_own=(pairwise.argmin(axis=-1) == k).mean(axis=0))


def labels(dataset: Dataset, sequence: np.ndarray, frame: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The true keypoints `(F, K, 2)` and box sizes `(F,)` of the frames `(sequence, frame)` in that order."""
    by_key = {(s.id, f.index): f for s in dataset.sequences for f in s.frames}
    missing = [key for key in zip(sequence.tolist(), frame.tolist(), strict=True) if key not in by_key]
    if missing:
        raise ValueError(f"{dataset.root}: no labels for predicted frames {missing[:3]}")
    frames = [by_key[key] for key in zip(sequence.tolist(), frame.tolist(), strict=True)]
    boxes = np.stack([f.bbox for f in frames])
    return np.stack([f.keypoints_2d for f in frames]), (boxes[:, 2:] - boxes[:, :2]).max(axis=1)


def report_folder(folder: Path, near: float = NEAR) -> NameReport:
    """The report of one evaluation output folder."""
    summary = json.loads((folder / "summary.json").read_text())
    dataset = read_dataset(summary["data"], summary["format"], summary["split"])
    with np.load(folder / "predictions.npz", allow_pickle=False) as npz:
        predicted, sequence, frame = npz["keypoints_px"], npz["sequence"], npz["frame"]
    true, box_size = labels(dataset, sequence, frame)
    return name_report(predicted, true, box_size, dataset.keypoints.names, near)


def print_report(report: NameReport, near: float) -> None:
    print(f"| keypoint | median err (box sizes) | near own (< {near}) | near any | nearest is own |")
    print("|---|---|---|---|---|")
    for i, name in enumerate(report.names):
        print(f"| {name} | {report.median_error[i]:.3f} | {report.near_own[i]:.2f} | {report.near_any[i]:.2f} | "
              f"{report.nearest_is_own[i]:.2f} |")
    print(f"| all | {np.median(report.median_error):.3f} | {report.near_own.mean():.2f} | "
          f"{report.near_any.mean():.2f} | {report.nearest_is_own.mean():.2f} (chance {1 / len(report.names):.2f}) |")


def smoke_test() -> None:
    """Ground truth with keypoints 0 and 1 swapped: near any everywhere, near own and nearest-is-own 0 for those
    two and 1 for the rest."""
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp) / "data"
        generate(root, SynthConfig(format="spades", sequences=3, frames=4, width=320, height=240, focal=260.0,
                                   seed=3))
        dataset = read_dataset(root, "spades", "train")
        frames = [(s.id, f.index) for s in dataset.sequences for f in s.frames]
        true, box_size = labels(dataset, np.array([s for s, _ in frames]), np.array([f for _, f in frames]))
        swapped = true[:, [1, 0, *range(2, true.shape[1])]]
        print_report(name_report(swapped, true, box_size, dataset.keypoints.names), NEAR)


def main() -> None:
    evaluation_folder_main(
        __doc__, lambda parser: parser.add_argument("--near", type=float, default=NEAR,
                                                    help="the distance that counts as found, in box sizes"),
        smoke_test, lambda folder, args: print_report(report_folder(folder, args.near), args.near))


if __name__ == "__main__":
    main()
