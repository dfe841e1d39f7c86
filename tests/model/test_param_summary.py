"""Parameter counts against the paper (tab:spades), counted for 11 keypoints on the meta device."""

from __future__ import annotations

import json

import pytest

from talon.config.schema import load_config
from talon.model.summary import PAPER_NUM_KEYPOINTS, format_table, parameter_table, table_dict


@pytest.mark.parametrize(("preset", "overrides", "trainable_m", "total_m"), [
    ("vitb16_paper", [], 4.20, 89.86),
    ("vits16_paper", [], 3.36, 24.96),
    ("vitb16_paper", ["model.adapter.placement=none"], 1.05, None),
])
def test_parameter_counts_match_the_paper(preset: str, overrides: list[str], trainable_m: float,
                                          total_m: float | None) -> None:
    assert PAPER_NUM_KEYPOINTS == 11
    rows = {r["part"]: r for r in parameter_table(load_config(preset, overrides))}
    assert rows["total"]["trainable"] / 1e6 == pytest.approx(trainable_m, rel=0.10)
    if total_m is not None:
        assert rows["total"]["total"] / 1e6 == pytest.approx(total_m, rel=0.10)
    assert rows["backbone"]["trainable"] == 0 and rows["adapters"]["frozen"] == rows["decoder"]["frozen"] == 0
    assert rows["total"]["trainable"] == rows["adapters"]["trainable"] + rows["decoder"]["trainable"]
    if "model.adapter.placement=none" in overrides:
        assert rows["adapters"]["total"] == 0


def test_decoder_count_is_the_closed_form_for_c_m_180() -> None:
    rows = {r["part"]: r for r in parameter_table(load_config("vitb16_paper").model)}
    c, d, k = 180, 768, 11
    conv3 = 9 * c * c + c
    want = (d * c + c) + 3 * conv3 + (3 * c + c) + (c * c + c) + 1 + (c * k + k)
    assert rows["decoder"]["trainable"] == want
    adapter = (d * 128 + 128) + (9 * 128 * 128 + 128) + (3 * 128 * 128 + 128) + (128 * d + d) + 1
    assert rows["adapters"]["trainable"] == 8 * adapter


def test_format_and_dict() -> None:
    rows = parameter_table(load_config("vitb16_paper").model)
    text = format_table(rows)
    assert "4.20" in text.splitlines()[-1] and "89,873,636" in text
    assert json.loads(json.dumps(rows)) == rows
    data = table_dict(rows)
    assert data["total"]["trainable"] == rows[-1]["trainable"] == 4_204_004
    assert set(data) == {"backbone", "adapters", "decoder", "total"}
