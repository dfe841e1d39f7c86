"""How much of a model's rotation error is a near-symmetry of the target? From an evaluation's per-frame poses.

A target whose keypoints a rotation nearly maps onto themselves (the legacy target, `talon synth --target
legacy`, under a half turn about its boom axis, body z: bus and wings map onto themselves and only the antenna
tip moves) gives a model two poses whose keypoints look alike (its look tells them apart: the bus's silver -x
face, the star tracker on +x). A model that confuses them is wrong by that rotation, a rotation error near 180
deg, while finding the attitude up to it. This reads one `talon evaluate` output folder (its
`per_frame.csv` and the keypoint model of the dataset its `summary.json` names), finds the axis rotations that
map the keypoints onto themselves within `--tolerance` (relative to the model's extent,
`talon.geometry.symmetry`), and prints, per such rotation `R_g`, the share of frames whose prediction is
nearest to `R_gt R_g`, then the rotation error against the label and up to those rotations (the least over
`R_gt R_g`, as `talon.geometry.metrics` measures a symmetric model). Failed frames count as 180 deg in both.
A last row gives the same figures for uniformly random predictions, the chance level of each.

    python research/near_symmetries.py work/evaluations/champion-test [--tolerance 0.3]
    python research/near_symmetries.py --smoke-test   # closed-form poses: half of them turned about z
"""

from __future__ import annotations

import csv
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from _evaluation_cli import evaluation_folder_main
from scipy.spatial.transform import Rotation

from talon.data.formats import read_dataset
from talon.geometry.metrics import WORST_E_R_DEG, equivalent_poses
from talon.geometry.symmetry import symmetry_rotations

TOLERANCE = 0.3  # of the keypoint model's extent: the legacy target's antenna tip moves 0.25 under its half turn
BELOW_DEG = 30.0
CHANCE_SAMPLES = 100_000


@dataclass(frozen=True)
class SymmetryReport:
    """`rotations (G, 3, 3)` identity first; `nearest (G,)` the share of successful frames nearest to each;
    `error_deg (F,)` against the label and `folded_deg (F,)` up to the rotations."""

    rotations: np.ndarray
    nearest: np.ndarray
    error_deg: np.ndarray
    folded_deg: np.ndarray


def symmetry_report(q_gt: np.ndarray, q: np.ndarray, ok: np.ndarray, rotations: np.ndarray) -> SymmetryReport:
    """q_gt, q `(F, 4)` xyzw (a failed frame's `q` may be anything); ok `(F,)`; rotations `(G, 3, 3)`, the
    identity first."""
    q = np.where(ok[:, None], q, [0.0, 0.0, 0.0, 1.0])
    angles = np.degrees(equivalent_poses(q_gt, q, rotations)[1])  # (F, G): to each R_gt R_g
    nearest = np.bincount(angles[ok].argmin(axis=1), minlength=len(rotations)) / max(int(ok.sum()), 1)
    return SymmetryReport(rotations=rotations, nearest=nearest, error_deg=np.where(ok, angles[:, 0], WORST_E_R_DEG),
                          folded_deg=np.where(ok, angles.min(axis=1), WORST_E_R_DEG))


def read_folder(folder: Path, tolerance: float = TOLERANCE) -> SymmetryReport:
    """The report of one evaluation output folder."""
    summary = json.loads((folder / "summary.json").read_text())
    points = read_dataset(summary["data"], summary["format"], summary["split"]).keypoints.points
    with open(folder / "per_frame.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    if not rows:
        raise ValueError(f"{folder / 'per_frame.csv'}: no frames")
    q_gt = np.array([[float(r[f"q{c}_gt"]) for c in "xyzw"] for r in rows])
    q = np.array([[float(r[f"q{c}"] or "nan") for c in "xyzw"] for r in rows])  # blank where PnP failed
    ok = np.array([r["pnp_ok"] == "1" for r in rows])
    return symmetry_report(q_gt, q, ok, symmetry_rotations(points, tolerance))


def describe(rotation: np.ndarray) -> str:
    """`identity` or `180 deg about (0, 0, 1)`, the rotation's angle and axis in the body frame."""
    vector = Rotation.from_matrix(rotation).as_rotvec()
    angle = np.linalg.norm(vector)
    if angle < 1e-9:
        return "identity"
    return f"{np.degrees(angle):.0f} deg about ({', '.join(f'{v:.2g}' for v in vector / angle)})"


def chance(rotations: np.ndarray, samples: int = CHANCE_SAMPLES) -> SymmetryReport:
    """The report of uniformly random predictions (seeded) against the identity."""
    q = Rotation.random(samples, random_state=0).as_quat()
    return symmetry_report(np.tile([0.0, 0.0, 0.0, 1.0], (samples, 1)), q, np.ones(samples, bool), rotations)


def print_report(report: SymmetryReport) -> None:
    print("| rotation R_g (body frame) | frames nearest R_gt R_g |")
    print("|---|---|")
    for rotation, share in zip(report.rotations, report.nearest, strict=True):
        print(f"| {describe(rotation)} | {share:.2f} |")
    print()
    print(f"| E_R | median deg | mean deg | share below {BELOW_DEG:.0f} deg |")
    print("|---|---|---|---|")
    random = chance(report.rotations)
    for name, error in (("against the label", report.error_deg), ("up to the rotations", report.folded_deg),
                        ("random, against the label", random.error_deg), ("random, up to the rotations",
                                                                          random.folded_deg)):
        print(f"| {name} | {np.median(error):.1f} | {error.mean():.1f} | {(error < BELOW_DEG).mean():.2f} |")


def smoke_test() -> None:
    """Four frames predicted 10 deg off about x, two of them also turned by the half turn about z: nearest
    identity 0.5, half turn 0.5; E_R 10 and 180 deg against the label (a half turn composed with a small
    turn about a perpendicular axis is still a half turn), 10 up to the rotations."""
    points = np.array([[1.0, 0.5, 0.2], [-1.0, -0.5, 0.2], [1.0, -0.5, -0.2], [-1.0, 0.5, -0.2], [0.0, 0.0, 1.0]])
    q_gt = Rotation.random(4, random_state=0)
    off = q_gt * Rotation.from_euler("x", 10.0, degrees=True)
    turned = [off[i] * Rotation.from_euler("z", 180.0 if i % 2 else 0.0, degrees=True) for i in range(4)]
    q = np.stack([r.as_quat() for r in turned])
    print_report(symmetry_report(q_gt.as_quat(), q, np.ones(4, bool), symmetry_rotations(points, TOLERANCE)))


def main() -> None:
    evaluation_folder_main(
        __doc__, lambda parser: parser.add_argument(
            "--tolerance", type=float, default=TOLERANCE,
            help="how far a rotated keypoint may lie from another, relative to the model's extent"),
        smoke_test, lambda folder, args: print_report(read_folder(folder, args.tolerance)))


if __name__ == "__main__":
    main()
