"""Parity of an export with the torch fp32 path, and the clips INT8 calibration uses.

Both come from one recorded evaluation: the torch estimator runs `talon evaluate`'s per-sequence prediction
(`predict_with`, crop `gt`) with its network wrapped in a `Recorder`, which keeps every clip the network saw and
what it answered. The export then runs on exactly those clips, so the keypoint difference is the network's
alone; the poses are recovered by the same PnP from both, and their difference is what a user would see.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from talon.data.formats.base import Dataset
from talon.evaluate.job import predict_with
from talon.evaluate.predict import SequencePrediction
from talon.geometry.rotations import quat_angle
from talon.inference import ModelOutput, Network, PoseEstimator

PARITY_TOLERANCE = 1e-3  # normalised crop units (half the crop side is 1): the target for fp32


@dataclass
class Recorder:
    """A `Network` that runs `inner` and keeps each input `(N, T, 3, S, S)` and output."""

    inner: Network
    inputs: list[np.ndarray] = field(default_factory=list)
    outputs: list[ModelOutput] = field(default_factory=list)

    @property
    def backend(self) -> str:
        return self.inner.backend

    @property
    def precision(self) -> str:
        return self.inner.precision

    splits = False  # records whole-network calls only

    def __call__(self, x: np.ndarray) -> ModelOutput:
        out = self.inner(x)
        self.inputs.append(x)
        self.outputs.append(out)
        return out


def recorded_run(estimator: PoseEstimator, dataset: Dataset, sequences: int
                 ) -> tuple[list[SequencePrediction], Recorder]:
    """The first `sequences` sequences of `dataset` through `estimator` (crop `gt`), with what its network saw."""
    recorder = Recorder(estimator.network)
    recording = PoseEstimator(recorder, estimator.cfg, estimator.keypoints)
    count = min(sequences, len(dataset.sequences))
    return [predict_with(recording, dataset, i, "gt") for i in range(count)], recorder


def _stats(values: np.ndarray) -> dict[str, float]:
    return {"max": float(values.max()), "median": float(np.median(values)), "mean": float(values.mean())}


def parity_report(reference: list[SequencePrediction], recorder: Recorder, other: PoseEstimator,
                  dataset: Dataset) -> dict:
    """Keypoint and confidence differences of `other` on the recorded clips, and the pose differences between
    `reference` (torch) and `other`'s own predictions of the same sequences."""
    coords, conf = [], []
    for x, ref in zip(recorder.inputs, recorder.outputs, strict=True):
        out = other.network(x)
        coords.append(np.abs(out.coords - ref.coords).max(axis=-1).ravel())  # per keypoint, worse of (x, y)
        conf.append(np.abs(out.confidence - ref.confidence).ravel())
    d_coords, d_conf = np.concatenate(coords), np.concatenate(conf)
    mine = [predict_with(other, dataset, i, "gt") for i in range(len(reference))]
    both = list(zip(reference, mine, strict=True))
    ok = np.concatenate([a.ok & b.ok for a, b in both])
    rot = np.degrees(np.concatenate([quat_angle(a.q, b.q) for a, b in both]))[ok]
    t_rel = np.concatenate([np.linalg.norm(a.t - b.t, axis=1) / np.linalg.norm(a.t, axis=1) for a, b in both])[ok]
    agree = np.concatenate([a.ok == b.ok for a, b in both])
    return {"backend": other.backend, "reference": "torch fp32", "clips": len(recorder.inputs),
            "frames": int(sum(len(a.ok) for a in reference)), "sequences": [a.sequence for a in reference],
            "keypoints_abs_diff": _stats(d_coords), "confidence_abs_diff": _stats(d_conf),
            "tolerance": PARITY_TOLERANCE, "within_tolerance": bool(d_coords.max() <= PARITY_TOLERANCE),
            "pose_rotation_diff_deg": _stats(rot) if rot.size else None,
            "pose_translation_rel_diff": _stats(t_rel) if t_rel.size else None,
            "pnp_outcome_agreement": float(agree.mean())}


def format_report(report: dict) -> str:
    """Markdown of one parity report."""
    def row(label: str, s: dict | None, fmt: str) -> str:
        if s is None:
            return f"| {label} | - | - | - |"
        return f"| {label} | {s['max']:{fmt}} | {s['median']:{fmt}} | {s['mean']:{fmt}} |"

    verdict = "within" if report["within_tolerance"] else "NOT within"
    return "\n".join([
        f"# Parity: {report['backend']} against {report['reference']}", "",
        f"{report['clips']} clips, {report['frames']} frames of {len(report['sequences'])} sequences (crop `gt`). "
        f"Keypoints {verdict} {report['tolerance']:g} (normalised crop units).", "",
        "| difference | worst | median | mean |", "|---|---|---|---|",
        row("keypoints (normalised)", report["keypoints_abs_diff"], ".3g"),
        row("confidence", report["confidence_abs_diff"], ".3g"),
        row("pose rotation (deg)", report["pose_rotation_diff_deg"], ".3g"),
        row("pose translation (relative)", report["pose_translation_rel_diff"], ".3g"), "",
        f"PnP succeeded or failed alike on {100 * report['pnp_outcome_agreement']:.1f} % of frames.", ""])
