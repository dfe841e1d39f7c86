"""Evaluation plots (PNG): per-sequence trajectories, keypoints and 3D boxes on frames, error against distance.

- `trajectory_<sequence>.png`: predicted vs ground-truth `Tx, Ty, Tz` over frames and `E_R_deg` over frames
  (failed PnP frames are marked with a cross at the bottom of each panel);
- `qualitative.png`: one frame per range bin (near, medium, far; the frame of median distance in its bin),
  zoomed on the target: ground-truth keypoints (green), predicted keypoints (red) and the keypoint model's 3D
  bounding box projected with the predicted pose (orange) and the ground-truth pose (cyan, dashed);
- `error_vs_distance.png`: `E_t_norm` and `E_R_deg` against `||t||` with the median of each range bin.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from talon.data.formats.base import Dataset, read_image_rgb
from talon.evaluate.results import FrameTable
from talon.geometry.box import BOX_EDGES, box_corners
from talon.geometry.camera import project
from talon.geometry.metrics import DEPTH_BINS
from talon.geometry.rotations import quat_to_matrix
from talon.tracking.plots import plt, save_figure

ZOOM = 1.6  # qualitative panels show the ground-truth box enlarged by this factor (at least MIN_ZOOM_PX)
MIN_ZOOM_PX = 96.0


def _safe(name: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", name)


def trajectory(table: FrameTable, sequence: str, path: Path) -> Path:
    """`Tx, Ty, Tz` predicted vs ground truth and `E_R_deg` (log axis) over the frames of `sequence`."""
    sel = table.sequence == sequence
    frames, ok = table.frame[sel], table.ok[sel]
    fig, axes = plt.subplots(4, 1, figsize=(8.0, 8.5), sharex=True)
    for i, (ax, axis) in enumerate(zip(axes[:3], "xyz", strict=True)):
        ax.plot(frames, table.t_gt[sel, i], color="black", lw=1.6, label="ground truth")
        ax.plot(frames, np.where(ok, table.t[sel, i], np.nan), color="tab:red", lw=1.0, marker=".", ms=3,
                label="predicted")
        ax.set_ylabel(f"T{axis} (m)")
        ax.grid(alpha=0.3)
    rot = np.maximum(table.metrics["E_R_deg"][sel], 1e-6)  # log axis: an exact pose shows at the floor
    axes[3].plot(frames, rot, color="tab:blue", marker=".", ms=3)
    axes[3].set_ylabel("E_R (deg)")
    axes[3].set_yscale("log")
    axes[3].grid(alpha=0.3, which="both")
    for ax in axes:
        if (~ok).any():
            ax.plot(frames[~ok], np.full((~ok).sum(), ax.get_ylim()[0]), "x", color="tab:orange", ms=6,
                    clip_on=False, label="PnP failed")
    axes[-1].set_xlabel("frame")
    axes[0].legend(fontsize=8, loc="best")
    fig.suptitle(f"{sequence}: translation and rotation error over frames")
    return save_figure(fig, path)


def _samples(table: FrameTable) -> list[tuple[str, int]]:
    """(bin name, row) of the readable frame of median distance in each non-empty range bin."""
    distance, bins = np.linalg.norm(table.t_gt, axis=1), table.depth_bin
    out = []
    for b, name in enumerate(DEPTH_BINS):
        rows = np.flatnonzero((bins == b) & table.readable)  # an unreadable image cannot be drawn
        if rows.size:
            out.append((name, int(rows[np.argsort(distance[rows])[rows.size // 2]])))
    return out


def qualitative(table: FrameTable, dataset: Dataset, path: Path) -> Path:
    """Keypoints and the projected 3D box on the frame of median distance in each range bin, zoomed."""
    cameras = {s.id: s.camera for s in dataset.sequences}
    gt_2d = {(s.id, f.index): f.keypoints_2d for s in dataset.sequences for f in s.frames}
    points = dataset.keypoints.points
    corners = box_corners(points.min(axis=0), points.max(axis=0))  # (8, 3) the keypoint model's 3D box
    samples = _samples(table)
    fig, axes = plt.subplots(1, len(samples), figsize=(4.6 * len(samples), 4.9), squeeze=False)
    for ax, (name, row) in zip(axes[0], samples, strict=True):
        seq, camera = table.sequence[row], cameras[table.sequence[row]]
        ax.imshow(read_image_rgb(table.image[row]))
        for q, t, color, style in ((table.q_gt[row], table.t_gt[row], "cyan", "--"),
                                   (table.q[row], table.t[row], "orange", "-")):
            if color == "orange" and not table.ok[row]:
                continue
            uv = project(corners, quat_to_matrix(q), t, camera)  # (8, 2)
            for i, j in BOX_EDGES:
                ax.plot(uv[[i, j], 0], uv[[i, j], 1], style, color=color, lw=1.2)
        gt = gt_2d[(seq, int(table.frame[row]))]
        ax.scatter(gt[:, 0], gt[:, 1], s=22, facecolors="none", edgecolors="lime", lw=1.2, label="ground truth")
        pred = table.keypoints_px[row]
        ax.scatter(pred[:, 0], pred[:, 1], s=22, marker="+", color="red", lw=1.2, label="predicted")
        centre = (gt.min(axis=0) + gt.max(axis=0)) / 2.0
        half = max(MIN_ZOOM_PX, ZOOM * float(np.max(gt.max(axis=0) - gt.min(axis=0)))) / 2.0
        ax.set_xlim(centre[0] - half, centre[0] + half)
        ax.set_ylim(centre[1] + half, centre[1] - half)
        ax.set_title(f"{name}: {seq} frame {int(table.frame[row])}, {np.linalg.norm(table.t_gt[row]):.1f} m\n"
                     f"E_R {table.metrics['E_R_deg'][row]:.1f} deg, E_t_norm {table.metrics['E_t_norm'][row]:.3f}",
                     fontsize=9)
        ax.axis("off")
    axes[0][0].legend(fontsize=8, loc="lower left")
    fig.suptitle("keypoints and projected 3D box (orange: predicted pose, cyan dashed: ground truth)")
    return save_figure(fig, path)


def error_vs_distance(table: FrameTable, path: Path) -> Path:
    """`E_t_norm` and `E_R_deg` of every frame against `||t||`, with each range bin's median."""
    distance, bins = np.linalg.norm(table.t_gt, axis=1), table.depth_bin
    fig, axes = plt.subplots(1, 2, figsize=(10.5, 3.8), gridspec_kw={"wspace": 0.3})
    for ax, key in zip(axes, ("E_t_norm", "E_R_deg"), strict=True):
        values = np.maximum(table.metrics[key], 1e-6)
        ax.scatter(distance[table.ok], values[table.ok], s=8, alpha=0.6, label="frames")
        if (~table.ok).any():
            ax.scatter(distance[~table.ok], values[~table.ok], s=14, marker="x", color="tab:orange",
                       label="PnP failed (worst pose)")
        for b, name in enumerate(DEPTH_BINS):
            sel = bins == b
            if sel.any():
                ax.plot([distance[sel].min(), distance[sel].max()], [np.median(values[sel])] * 2, color="black",
                        lw=2.0)
                ax.annotate(name, (distance[sel].mean(), np.median(values[sel])), textcoords="offset points",
                            xytext=(0, 5), ha="center", fontsize=8)
        ax.set_yscale("log")
        ax.set_xlabel("distance ||t|| (m)")
        ax.set_ylabel(key)
        ax.grid(alpha=0.3, which="both")
    axes[0].legend(fontsize=8)
    fig.suptitle("error against distance (black: median per range bin)")
    return save_figure(fig, path)


def all_plots(table: FrameTable, dataset: Dataset, folder: Path) -> list[Path]:
    """Every plot of this module under `folder`."""
    paths = [trajectory(table, s.id, folder / f"trajectory_{_safe(s.id)}.png") for s in dataset.sequences]
    return [*paths, qualitative(table, dataset, folder / "qualitative.png"),
            error_vs_distance(table, folder / "error_vs_distance.png")]
