"""Per-frame table, summary and their files: `per_frame.csv`, `predictions.npz`, `summary.json`, `summary.md`.

`per_frame.csv` starts with `CSV_COLUMNS` in that order (quaternions xyzw, metres, `pnp_ok` 0/1) and goes on
with `distance` (`||t_gt||`, m), `depth_bin` (near / medium / far, WDR-6D's split of `tz_gt` over the whole
evaluated set), `reprojection_px` (RMS over the keypoints PnP kept) and `image`. A frame whose PnP failed has
`pnp_ok` 0 and empty predicted pose, `ADD` and `reprojection_px` cells; its other errors are the worst pose's
(metric definitions and that convention are `talon.geometry.metrics`').
"""

from __future__ import annotations

import csv
import io
import math
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from talon.cli.errors import InputError
from talon.data.formats.base import Dataset, KeypointModel
from talon.evaluate.near_turn import near_turn
from talon.evaluate.predict import PER_FRAME, SequencePrediction
from talon.geometry.metrics import DEPTH_BINS, depth_bins, frame_metrics, summarize
from talon.storage.files import atomic_write_bytes, atomic_write_json, atomic_write_text

CSV_COLUMNS = ("sequence", "frame", "qx_gt", "qy_gt", "qz_gt", "qw_gt", "tx_gt", "ty_gt", "tz_gt",
               "qx", "qy", "qz", "qw", "tx", "ty", "tz", "E_t", "E_t_norm", "E_R_deg", "E_P", "ADD", "pnp_ok")
EXTRA_COLUMNS = ("distance", "depth_bin", "reprojection_px", "image")
HEADLINE = ("E_t_norm", "E_R_deg", "E_P", "E_P_speedplus")
NEAR_TURN_KEY = "near_turn"  # the summary's near-symmetry read-out (`talon.evaluate.near_turn`)


@dataclass
class FrameTable:
    """All evaluated frames in dataset order: ground truth, predictions (`PER_FRAME`, as in
    `SequencePrediction`) and per-frame metrics, `(N, ...)`."""

    sequence: np.ndarray
    frame: np.ndarray
    image: np.ndarray
    q_gt: np.ndarray
    t_gt: np.ndarray
    q: np.ndarray
    t: np.ndarray
    ok: np.ndarray
    keypoints_px: np.ndarray
    confidence: np.ndarray
    reprojection_px: np.ndarray
    crops: np.ndarray
    readable: np.ndarray
    metrics: dict[str, np.ndarray]

    @property
    def depth_bin(self) -> np.ndarray:
        return depth_bins(self.t_gt[:, 2])


def frame_table(dataset: Dataset, predictions: Mapping[str, SequencePrediction]) -> FrameTable:
    """Join the labels of `dataset` with one prediction per sequence (keyed by sequence id)."""
    missing = [s.id for s in dataset.sequences if s.id not in predictions]
    if missing:
        raise InputError(f"predictions: no prediction for sequences {missing}")
    frames = [(s.id, f) for s in dataset.sequences for f in s.frames]
    preds = [predictions[s.id] for s in dataset.sequences]

    def cat(name: str) -> np.ndarray:
        return np.concatenate([getattr(p, name) for p in preds])

    q_gt = np.stack([f.q for _, f in frames])
    t_gt = np.stack([f.t for _, f in frames])
    per_frame = {name: cat(name) for name in PER_FRAME}
    per_frame["ok"], per_frame["readable"] = per_frame["ok"].astype(bool), per_frame["readable"].astype(bool)
    return FrameTable(sequence=np.array([s for s, _ in frames]), frame=np.array([f.index for _, f in frames]),
                      image=np.array([str(f.image) for _, f in frames]), q_gt=q_gt, t_gt=t_gt, **per_frame,
                      metrics=frame_metrics(dataset.keypoints.points, q_gt, t_gt, per_frame["q"], per_frame["t"],
                                            per_frame["ok"]))


def summary(table: FrameTable, keypoints: KeypointModel, info: Mapping[str, object]) -> dict:
    """`info` (model, data, split, crop, ...), the metrics of `talon.geometry.metrics.summarize` and the
    near-symmetry read-out of `keypoints` (`near_turn`, under `NEAR_TURN_KEY`)."""
    metrics = summarize(table.metrics, table.ok, keypoints.diameter, table.t_gt[:, 2], table.sequence)
    unreadable = [str(image) for image, readable in zip(table.image, table.readable, strict=True) if not readable]
    return {**info, "sequences": len(metrics["per_sequence"]), **metrics, "unreadable": len(unreadable),
            "unreadable_frames": unreadable,
            NEAR_TURN_KEY: near_turn(keypoints.points, keypoints.diameter, table.q_gt, table.q, table.ok)}


def _cell(value: object) -> str:
    if isinstance(value, float | np.floating):
        return "" if math.isnan(value) else f"{value:.9g}"
    return str(value)


def write_csv(table: FrameTable, path: Path) -> Path:
    """`per_frame.csv`: `CSV_COLUMNS`, then `EXTRA_COLUMNS`; NaN (a failed frame's pose, its `ADD`) is empty."""
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(CSV_COLUMNS + EXTRA_COLUMNS)
    bins = table.depth_bin
    for i in range(len(table.sequence)):
        m = {k: table.metrics[k][i] for k in ("E_t", "E_t_norm", "E_R_deg", "E_P", "ADD")}
        row = [table.sequence[i], int(table.frame[i]), *table.q_gt[i], *table.t_gt[i], *table.q[i], *table.t[i],
               *m.values(), int(table.ok[i]), float(np.linalg.norm(table.t_gt[i])), DEPTH_BINS[bins[i]],
               float(table.reprojection_px[i]), table.image[i]]
        writer.writerow([_cell(v) for v in row])
    return atomic_write_text(path, buf.getvalue())


def write_predictions(table: FrameTable, path: Path) -> Path:
    """Keypoints and crops beside the CSV (`np.load(..., allow_pickle=False)` reads it)."""
    buf = io.BytesIO()
    np.savez_compressed(buf, sequence=table.sequence.astype(str), frame=table.frame,
                        **{name: getattr(table, name) for name in PER_FRAME})
    return atomic_write_bytes(path, buf.getvalue())


def finite(obj: object) -> object:
    """`obj` with NaN floats (an empty range bin, a metric of no frames) as None, for JSON."""
    if isinstance(obj, Mapping):
        return {k: finite(v) for k, v in obj.items()}
    return None if isinstance(obj, float) and math.isnan(obj) else obj


def _fmt(value: object, digits: int = 4) -> str:
    return "-" if not isinstance(value, int | float) or math.isnan(value) else f"{value:.{digits}f}"


def summary_markdown(s: Mapping) -> str:
    """The summary as markdown: what was evaluated, the headline table, ADD-0.1d by range, per sequence."""
    lines = [f"# Evaluation: {s['model']} on {s['format']}:{s['data']} ({s['split']})", "",
             f"{s['frames']} frames in {s['sequences']} sequences; crop `{s['crop']}`; "
             f"backend `{s.get('backend', 'torch')}`; read-out `{s.get('readout', 'expectation')}`; "
             f"{s['failures']} failed frames (counted as the worst pose), {s['unreadable']} of them unreadable "
             "images.", "",
             "| metric | mean | median |", "|---|---|---|"]
    lines += [f"| {k} | {_fmt(s[k])} | {_fmt(s[k + '_median'])} |" for k in HEADLINE]
    lines += ["", "| ADD-0.1d | overall | near | medium | far |", "|---|---|---|---|---|",
              "| accuracy | " + " | ".join(_fmt(s[k]) for k in ("ADD_0.1d", *(f"ADD_0.1d_{b}" for b in DEPTH_BINS)))
              + " |", "", "| sequence | frames | failures | E_t_norm | E_R_deg | E_P | ADD-0.1d |",
              "|---|---|---|---|---|---|---|"]
    for seq, row in s["per_sequence"].items():
        lines.append(f"| {seq} | {row['frames']} | {row['failures']} | {_fmt(row['E_t_norm'])} | "
                     f"{_fmt(row['E_R_deg'], 2)} | {_fmt(row['E_P'])} | {_fmt(row['ADD_0.1d'])} |")
    if NEAR_TURN_KEY in s:
        t = s[NEAR_TURN_KEY]
        axis = ", ".join(f"{v:+.2f}" for v in t["turn_axis"])
        lines += ["", "## Near-symmetry read-out", "",
                  f"The keypoints' best-matching turn: {t['turn_deg']:.1f} deg about ({axis}), keypoint margin "
                  f"{100 * t['keypoint_margin']:.2f} % of the diameter. Frames nearer that turned pose than the true "
                  f"one: {_fmt(t['nearer_turn'], 3)} of {t['frames']} (chance {t['chance']:.2f}); median E_R up to "
                  f"the turn {_fmt(t['E_R_deg_up_to_turn_median'], 2)} deg."]
    if "online" in s:  # mode `both`: the stream's causal windows against the offline ones
        lines += ["", "## Online (causal windows, as the stream answers) against offline", "",
                  "| metric | offline | online | online - offline |", "|---|---|---|---|"]
        keys = [*HEADLINE, *(f"{k}_median" for k in HEADLINE), "ADD_0.1d"]
        lines += [f"| {k} | {_fmt(s[k])} | {_fmt(s['online'][k])} | {_fmt(s['online_minus_offline'].get(k))} |"
                  for k in keys]
        lines.append(f"| failures | {s['failures']} | {s['online']['failures']} | "
                     f"{s['online']['failures'] - s['failures']} |")
    return "\n".join(lines) + "\n"


def write_summary(s: Mapping, folder: Path) -> tuple[Path, Path]:
    """`summary.json` (NaN, an empty range bin, as null) and `summary.md` in `folder`."""
    s = finite(s)
    return atomic_write_json(folder / "summary.json", s), atomic_write_text(folder / "summary.md",
                                                                            summary_markdown(s))
