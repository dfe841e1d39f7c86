"""Parameter counts per part (backbone, adapters, decoder) for `talon params` and the paper check.

The model is built on the meta device (no memory, no weights read), so counting ViT-B takes a second.
Rows are plain dicts, so `json.dumps(rows)` works as is.
"""

from __future__ import annotations

from typing import Any, TypedDict

import torch

from talon.config.schema import ModelConfig, TalonConfig
from talon.model.talon import build_model

PARTS = ("backbone", "adapters", "decoder")
PAPER_NUM_KEYPOINTS = 11  # the keypoint count the parameter table is reported for (paper tab:spades)


class ParamRow(TypedDict):
    part: str
    trainable: int
    frozen: int
    total: int


def parameter_table(cfg: ModelConfig | TalonConfig, num_keypoints: int = PAPER_NUM_KEYPOINTS) -> list[ParamRow]:
    """Rows `{part, trainable, frozen, total}` for each part and a final `total` row (parameters, not buffers)."""
    model_cfg = cfg.model if isinstance(cfg, TalonConfig) else cfg
    with torch.device("meta"):
        model = build_model(model_cfg, num_keypoints, load_weights=False)
    rows: list[ParamRow] = []
    for part in (*PARTS, *(["dense_head"] if model.dense_head is not None else [])):
        params = list(getattr(model, part).parameters())
        trainable = sum(p.numel() for p in params if p.requires_grad)
        total = sum(p.numel() for p in params)
        rows.append(ParamRow(part=part, trainable=trainable, frozen=total - trainable, total=total))
    trainable, frozen = sum(r["trainable"] for r in rows), sum(r["frozen"] for r in rows)
    rows.append(ParamRow(part="total", trainable=trainable, frozen=frozen, total=trainable + frozen))
    return rows


def table_dict(rows: list[ParamRow]) -> dict[str, Any]:
    """JSON-able `{part: {trainable, frozen, total}}`."""
    return {r["part"]: {k: r[k] for k in ("trainable", "frozen", "total")} for r in rows}


def format_table(rows: list[ParamRow]) -> str:
    """A fixed-width text table in millions of parameters, exact counts in the last column."""
    lines = [f"{'part':<10}{'trainable (M)':>15}{'frozen (M)':>12}{'total (M)':>11}{'total':>14}"]
    for r in rows:
        lines.append(f"{r['part']:<10}{r['trainable'] / 1e6:>15.2f}{r['frozen'] / 1e6:>12.2f}"
                     f"{r['total'] / 1e6:>11.2f}{r['total']:>14,}")
    return "\n".join(lines)
