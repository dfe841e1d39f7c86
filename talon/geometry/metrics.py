"""The metrics users compare against the paper (DESIGN section 3), batched over frames.

`E_t = ||t_hat - t||` (m), `E_t_norm = E_t / ||t||`, `E_R_deg = 2 arccos |<q_hat, q>|` in degrees,
`E_P = E_R (radians) + E_t_norm` (the paper's tables print `E_R` in degrees beside this `E_P`),
`E_P_speedplus`: the SPEC2021 score, each component zeroed on its own below 0.169 deg / 2.173e-3 (spnv2's
`speed_score`). `ADD` is the mean distance between model points under both poses; `ADD_0.1d` counts
`ADD < 0.1 * diameter`, with WDR-6D's near/medium/far split: three equal-width bins of ground-truth depth
(`t_z`) between the set's minimum and maximum + 1e-5.

A keypoint model with rotational symmetries (`talon.geometry.symmetry`, the pretraining's boxes) fixes a pose
only up to them; given those rotations, `frame_metrics` measures each frame against the nearest of the
ground-truth's equivalent poses `R_gt R_g` (least `E_R`), as BOP's errors take the minimum over an object's
symmetries. The target spacecraft's asymmetric keypoints have only the identity, which leaves the metrics as
above.

A failed pose (PnP found none) is never left out, so a model cannot improve its score by failing: it counts as
the worst plausible pose, `E_R = 180 deg` and `E_t_norm = 1` (`E_t = ||t||`, `E_P = pi + 1`), and as a miss for
`ADD_0.1d`; its `ADD` is NaN and the `ADD` mean covers successful frames. Summaries also count failures.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np

from talon.geometry.camera import transform
from talon.geometry.rotations import matrix_to_quat, quat_angle, quat_to_matrix, rotation_angle

SPEEDPLUS_ROT_THRESHOLD_DEG = 0.169
SPEEDPLUS_POS_THRESHOLD = 2.173e-3
ADD_FRACTION = 0.1
WORST_E_R_DEG = 180.0  # a failed frame's rotation error
DEPTH_BINS = ("near", "medium", "far")
POSE_METRICS = ("E_t", "E_t_norm", "E_R_deg", "E_P", "E_P_speedplus", "ADD")


def pose_errors(q_gt: np.ndarray, t_gt: np.ndarray, q: np.ndarray, t: np.ndarray,
                ok: np.ndarray | None = None) -> dict[str, np.ndarray]:
    """Per-frame `E_t, E_t_norm, E_R_deg, E_P, E_P_speedplus` for `(N, 4)` xyzw and `(N, 3)` metres."""
    q_gt, t_gt, q, t = (np.atleast_2d(np.asarray(a, np.float64)) for a in (q_gt, t_gt, q, t))
    e_t = np.linalg.norm(t - t_gt, axis=-1)
    e_t_norm = e_t / np.linalg.norm(t_gt, axis=-1)
    e_r = quat_angle(q, q_gt)
    out = {
        "E_t": e_t,
        "E_t_norm": e_t_norm,
        "E_R_deg": np.degrees(e_r),
        "E_P": e_r + e_t_norm,
        "E_P_speedplus": np.where(e_r < np.radians(SPEEDPLUS_ROT_THRESHOLD_DEG), 0.0, e_r)
        + np.where(e_t_norm < SPEEDPLUS_POS_THRESHOLD, 0.0, e_t_norm),
    }
    if ok is not None:
        bad = ~np.asarray(ok, bool)
        worst = {"E_t": np.linalg.norm(t_gt, axis=-1), "E_t_norm": 1.0, "E_R_deg": WORST_E_R_DEG, "E_P": np.pi + 1.0,
                 "E_P_speedplus": np.pi + 1.0}
        out = {k: np.where(bad, worst[k], v) for k, v in out.items()}
    return out


def add_error(points: np.ndarray, q_gt: np.ndarray, t_gt: np.ndarray, q: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Mean distance (m) between model `points (M, 3)` under ground-truth and predicted poses, per frame."""
    p_gt = transform(points, quat_to_matrix(np.atleast_2d(q_gt)), np.atleast_2d(t_gt))
    p = transform(points, quat_to_matrix(np.atleast_2d(q)), np.atleast_2d(t))
    return np.linalg.norm(p - p_gt, axis=-1).mean(axis=-1)


def depth_bin_edges(depth: np.ndarray) -> np.ndarray:
    """The 4 edges of WDR-6D's near / medium / far bins over a set's ground-truth depths (m): three equal widths
    from the minimum to the maximum + 1e-5, as the SwissCube evaluation of WDR-6D's public code computes them
    (cvlab-epfl/wide-depth-range-pose, `evaluate.py`: `depth_bin_width = (depth_max + 1e-5 - depth_min) / 3`
    over every annotation's `T[2]`). The one definition of the bins: evaluation and dataset cards use it."""
    depth = np.asarray(depth, np.float64)
    return np.linspace(depth.min(), depth.max() + 1e-5, len(DEPTH_BINS) + 1)


def depth_bins(depth: np.ndarray) -> np.ndarray:
    """WDR-6D's split of `depth_bin_edges`: 0 near, 1 medium, 2 far."""
    edges = depth_bin_edges(depth)
    return np.clip(np.digitize(np.asarray(depth, np.float64), edges[1:-1]), 0, len(DEPTH_BINS) - 1)


def add_accuracy(add: np.ndarray, diameter: float, depth: np.ndarray, ok: np.ndarray | None = None) -> dict:
    """`ADD_0.1d` overall and per depth bin (fractions in [0, 1]); a failed pose counts as a miss."""
    hit = np.asarray(add) < ADD_FRACTION * diameter
    if ok is not None:
        hit &= np.asarray(ok, bool)
    bins = depth_bins(depth)
    out = {"ADD_0.1d": float(hit.mean())}
    for i, name in enumerate(DEPTH_BINS):
        sel = bins == i
        out[f"ADD_0.1d_{name}"] = float(hit[sel].mean()) if sel.any() else float("nan")
    return out


def equivalent_poses(q_gt: np.ndarray, q: np.ndarray, rotations: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The ground-truth rotation's equivalents `R_gt R_g` over `rotations (G, 3, 3)` `(N, G, 3, 3)`, and each
    one's angle to the prediction `q` `(N, G)` in radians (`q_gt (N, 4)`, `q (N, 4)` xyzw)."""
    candidates = quat_to_matrix(np.atleast_2d(q_gt))[:, None] @ np.asarray(rotations, np.float64)[None]  # (N, G, 3, 3)
    return candidates, rotation_angle(quat_to_matrix(np.atleast_2d(q))[:, None], candidates)


def nearest_symmetric(q_gt: np.ndarray, q: np.ndarray, rotations: np.ndarray) -> np.ndarray:
    """Per frame, the ground-truth rotation's equivalent `R_gt R_g` over `rotations (G, 3, 3)` nearest to the
    prediction `q`, as `(N, 4)` xyzw (`q_gt (N, 4)`, `q (N, 4)`)."""
    candidates, angles = equivalent_poses(q_gt, q, rotations)
    return matrix_to_quat(candidates[np.arange(len(candidates)), angles.argmin(axis=1)])


def frame_metrics(points: np.ndarray, q_gt: np.ndarray, t_gt: np.ndarray, q: np.ndarray, t: np.ndarray,
                  ok: np.ndarray, symmetries: np.ndarray | None = None) -> dict[str, np.ndarray]:
    """All per-frame metrics of `POSE_METRICS` (failed frames: the worst-pose values, `ADD` NaN). A failed
    frame's `q`, `t` may be anything, NaN included (they are replaced before any arithmetic). `symmetries`
    `(G, 3, 3)` (`symmetry_rotations` of the keypoint model): measure against the nearest equivalent pose."""
    ok = np.atleast_1d(np.asarray(ok, bool))
    q = np.where(ok[:, None], np.atleast_2d(q), [0.0, 0.0, 0.0, 1.0])
    t = np.where(ok[:, None], np.atleast_2d(t), np.atleast_2d(t_gt))
    if symmetries is not None:
        q_gt = nearest_symmetric(q_gt, q, symmetries)
    out = pose_errors(q_gt, t_gt, q, t, ok)
    out["ADD"] = np.where(ok, add_error(points, q_gt, t_gt, q, t), np.nan)
    return out


def summarize(per_frame: Mapping[str, np.ndarray], ok: np.ndarray, diameter: float, depth: np.ndarray,
              sequences: Sequence[str] | None = None) -> dict:
    """Means and medians of each metric over all frames (`ADD`: successful ones), `ADD_0.1d` with its bins,
    failure counts, and (when `sequences` is given, one id per frame) the same per sequence."""
    ok = np.asarray(ok, bool)
    add = np.nan_to_num(np.asarray(per_frame["ADD"], np.float64), nan=np.inf)

    def stats(sel: np.ndarray) -> dict:
        row: dict = {"frames": int(sel.sum()), "failures": int((~ok[sel]).sum())}
        for key in POSE_METRICS:
            vals = np.asarray(per_frame[key])[sel & ok if key == "ADD" else sel]
            row[key] = float(np.mean(vals)) if vals.size else float("nan")
            row[f"{key}_median"] = float(np.median(vals)) if vals.size else float("nan")
        return row

    everything = np.ones(len(ok), bool)
    summary = stats(everything)
    summary.update(add_accuracy(add, diameter, depth, ok))
    if sequences is not None:
        seqs = np.asarray(sequences)
        summary["per_sequence"] = {str(s): {**stats(seqs == s),
                                            "ADD_0.1d": float(((add < ADD_FRACTION * diameter) & ok)[seqs == s].mean())}
                                   for s in dict.fromkeys(seqs.tolist())}
    return summary
