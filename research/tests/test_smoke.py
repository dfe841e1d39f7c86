"""Each probe's `--smoke-test` runs to the end and prints its report: closed-form figures where the smoke case
has them (keypoint_names, near_symmetries), every backbone's row where it fits probes (feature_probe,
half_turn_probe)."""

import re
import subprocess
import sys
from pathlib import Path

RESEARCH = Path(__file__).resolve().parents[1]


def smoke(script: str, *args: str) -> str:
    done = subprocess.run([sys.executable, str(RESEARCH / script), "--smoke-test", *args], capture_output=True,
                          text=True, timeout=600, cwd=RESEARCH.parent)
    assert done.returncode == 0, done.stderr[-3000:]
    return done.stdout


def test_keypoint_names_finds_all_and_names_12_of_14_when_two_names_are_swapped():
    assert "| all | 0.000 | 0.86 | 1.00 | 0.86 (chance 0.07) |" in smoke("keypoint_names.py")


def test_near_symmetries_folds_the_half_turn_out_of_a_10_degree_error():
    out = smoke("near_symmetries.py")
    assert "| 180 deg about (0, 0, 1) | 0.50 |" in out
    assert "| up to the rotations | 10.0 | 10.0 | 1.00 |" in out


def test_the_foreign_render_writes_its_split_and_the_lens_moves_keypoints():
    out = smoke("foreign_render.py")
    moved = re.search(r"(\d+) frames written; the lens moves keypoints by up to ([0-9.]+) px", out)
    assert moved and int(moved.group(1)) > 0 and float(moved.group(2)) > 0


def test_feature_probe_reports_each_backbone_by_each_probe():
    rows = [line.split()[:2] for line in smoke("feature_probe.py").splitlines()]
    for backbone in ("random", "builtin:standin", "builtin:standin-body2"):
        assert [backbone, "ridge"] in rows and [backbone, "heatmap"] in rows


def test_half_turn_probe_reports_the_pixel_cnn_and_each_backbones_tokens():
    rows = [line.split()[:2] for line in smoke("half_turn_probe.py").splitlines()]
    assert ["pixels", "(CNN"] in rows and ["tokens", "random"] in rows and ["tokens", "builtin:standin"] in rows


def test_feature_probe_probes_the_backbone_its_config_overrides_describe():
    # the overrides before `--weights`, whose list would take them too
    out = smoke("feature_probe.py", "model.backbone.embed_dim=64", "model.backbone.num_heads=2", "--weights", "random")
    assert "linear probes of frozen 64-wide, 6-block backbones" in out
    rows = [line.split()[:2] for line in out.splitlines()]
    assert ["random", "ridge"] in rows and ["random", "heatmap"] in rows
