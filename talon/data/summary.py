"""A dataset at a glance: what `talon inspect` and the demo print after reading a split."""

from __future__ import annotations

import numpy as np

from talon.data.formats.base import Dataset
from talon.geometry.metrics import DEPTH_BINS, depth_bins


def summarize_dataset(ds: Dataset) -> dict:
    """Counts, depth range (metres and diameters), WDR-6D bin counts, visibility and box sizes of one split."""
    frames = [f for s in ds.sequences for f in s.frames]
    depth = np.array([f.t[2] for f in frames])
    vis = np.array([f.visibility.mean() for f in frames])
    side = np.array([max(f.bbox[2] - f.bbox[0], f.bbox[3] - f.bbox[1]) for f in frames])
    bins = np.bincount(depth_bins(depth), minlength=3)
    cam = ds.sequences[0].camera
    d = ds.keypoints.diameter
    return {
        "format": ds.format,
        "split": ds.split,
        "sequences": len(ds.sequences),
        "frames": len(frames),
        "keypoints": len(ds.keypoints.names),
        "diameter_m": d,
        "camera": f"{cam.width}x{cam.height}, fx={cam.K[0, 0]:.1f}, fy={cam.K[1, 1]:.1f}",
        "depth_m": [float(depth.min()), float(np.median(depth)), float(depth.max())],
        "depth_diameters": [float(depth.min() / d), float(depth.max() / d)],
        "depth_bins": {name: int(n) for name, n in zip(DEPTH_BINS, bins, strict=True)},
        "visible_keypoints": float(vis.mean()),
        "bbox_side_px": [float(side.min()), float(np.median(side)), float(side.max())],
    }


def format_summary(s: dict) -> str:
    lo, mid, hi = s["depth_m"]
    return (
        f"{s['format']}/{s['split']}: {s['sequences']} sequences, {s['frames']} frames, {s['keypoints']} keypoints, "
        f"camera {s['camera']}\n"
        f"  depth {lo:.2f} / {mid:.2f} / {hi:.2f} m (min / median / max) = "
        f"{s['depth_diameters'][0]:.1f}-{s['depth_diameters'][1]:.1f} diameters of {s['diameter_m']:.2f} m; "
        f"near/medium/far frames {s['depth_bins']['near']}/{s['depth_bins']['medium']}/{s['depth_bins']['far']}\n"
        f"  visible keypoints {100 * s['visible_keypoints']:.1f} %, box side "
        f"{s['bbox_side_px'][0]:.0f} / {s['bbox_side_px'][1]:.0f} / {s['bbox_side_px'][2]:.0f} px"
    )
