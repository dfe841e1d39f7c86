"""Plots people would rather look at than read: training curves (saved as PNG, logged to MLflow)."""

from __future__ import annotations

import io
from collections.abc import Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402  (the backend must be chosen before pyplot loads)

from talon.storage.files import atomic_write_bytes  # noqa: E402

CURVES = (("loss", ("train/loss", "val/loss")), ("heatmap loss", ("train/loss_hm", "val/loss_hm")),
          ("pose score E_P", ("val/E_P", "val/E_P_speedplus")), ("ADD-0.1d", ("val/ADD_0.1d",)))


def save_figure(fig: plt.Figure, path: Path) -> Path:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110, bbox_inches="tight")
    plt.close(fig)
    return atomic_write_bytes(path, buf.getvalue())


def training_curves(history: Sequence[dict[str, float]], path: Path, title: str = "") -> Path:
    """One panel per quantity of `CURVES`, metric against epoch."""
    fig, axes = plt.subplots(1, len(CURVES), figsize=(4.2 * len(CURVES), 3.4), layout="constrained")
    epochs = [row["epoch"] for row in history]
    for ax, (label, keys) in zip(axes, CURVES, strict=True):
        for key in keys:
            values = [row.get(key, float("nan")) for row in history]
            ax.plot(epochs, values, marker="o", label=key)
        ax.set_xlabel("epoch")
        ax.set_title(label)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.suptitle(title)
    return save_figure(fig, path)
