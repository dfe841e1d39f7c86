"""The synthetic generator: determinism, labels that match the pixels, valid poses over the configured ranges,
hard frames at the configured rate, the three layouts' files, bad arguments and crash safety."""

from __future__ import annotations

import argparse
import csv
import json
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

import talon.data.synthetic.generator as generator
from talon.cli.errors import InputError
from talon.data.formats import DatasetError, read_dataset
from talon.data.synthetic import (
    SynthConfig,
    add_cli_arguments,
    assign_splits,
    build_spacecraft,
    generate,
    run_from_args,
)
from talon.data.synthetic.effects import ECLIPSE, GLARE, hard_schedule
from talon.data.synthetic.materials import crinkle_texture
from talon.data.synthetic.render import ShadowMap, keypoint_visibility, render
from talon.data.synthetic.sequence import SequenceRenderer
from talon.data.synthetic.shading import Lighting
from talon.data.synthetic.trajectory import make_trajectory
from talon.geometry.camera import project
from talon.geometry.rotations import is_unit

ROOT = Path(__file__).resolve().parents[2]
SMALL = {"sequences": 3, "frames": 6, "width": 320, "height": 180}
SPLITS = ("train", "val", "test")


def _files(root: Path) -> dict[str, bytes]:
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


def test_same_seed_gives_identical_files_whatever_the_workers_and_another_seed_differs(tmp_path):
    a = _files(generate(tmp_path / "a", "spades", seed=5, workers=1, progress=False, **SMALL))
    b = _files(generate(tmp_path / "b", "spades", seed=5, workers=2, progress=False, **SMALL))
    c = _files(generate(tmp_path / "c", "spades", seed=6, workers=1, progress=False, **SMALL))
    assert len([k for k in a if k.endswith(".jpg")]) == 18
    assert a == b
    labels = [k for k in a if k.endswith("labels.csv")]
    assert labels and all(a[k] != c.get(k) for k in labels)
    assert all(a[k] != c[k] for k in a if k.endswith(".jpg") and k in c)


def test_visible_keypoints_fall_on_the_rendered_spacecraft():
    cfg = SynthConfig(seed=3, frames=8, width=320, height=180, hard_rate=0.0)
    kernel = np.ones((5, 5), np.uint8)
    on, hidden_on, n_visible, n_hidden = 0, 0, 0, 0
    for index in range(4):
        renderer = SequenceRenderer(cfg, index)
        for frame in renderer:
            mask = frame.layer.full_mask(cfg.width, cfg.height)
            near = cv2.dilate(mask.astype(np.uint8), kernel) > 0  # a landmark on a silhouette may round outside
            uv = np.rint(project(renderer.craft.keypoints, frame.R, frame.t, cfg.camera)).astype(int)
            inside = (uv[:, 0] >= 0) & (uv[:, 0] < cfg.width) & (uv[:, 1] >= 0) & (uv[:, 1] < cfg.height)
            for k in np.flatnonzero(inside):
                if frame.visibility[k]:
                    n_visible += 1
                    on += near[uv[k, 1], uv[k, 0]]
                else:  # hidden inside the image: something nearer covers it
                    n_hidden += 1
                    hidden_on += mask[uv[k, 1], uv[k, 0]]
    assert n_visible > 100 and n_hidden > 10
    assert on == n_visible
    assert hidden_on == n_hidden


def test_box_corners_behind_the_bus_are_hidden():
    craft, crinkle = build_spacecraft(), crinkle_texture()
    cam = SynthConfig(width=640, height=360).camera
    # Camera z along body -x: the bus' +x face looks at the camera, its -x corners lie right behind it.
    R = np.array([[0.0, -1.0, 0.0], [0.0, 0.0, 1.0], [-1.0, 0.0, 0.0]])
    t = np.array([0.0, 0.0, 12.0])
    light = Lighting(sun=np.array([0.0, 0.0, -1.0]), intensity=1.0, ambient=np.zeros(3))
    layer = render(craft, crinkle, R, t, cam, light)
    vis = keypoint_visibility(layer, craft.keypoints, R, t, cam, tolerance=0.1)
    names = np.array(craft.names)
    front = np.char.startswith(names, "bus_+x")
    back = np.char.startswith(names, "bus_-x")
    assert vis[front].all() and not vis[back].any()
    # The front face is lit head-on (sun behind the camera): its centre is bright.
    centre = np.rint(project(np.array([[0.5, 0.0, 0.0]]), R, t, cam)[0]).astype(int) - [layer.x0, layer.y0]
    assert layer.mask[centre[1], centre[0]] and layer.radiance[centre[1], centre[0]].max() > 0.1


def test_the_bus_shadows_the_inner_rim_of_the_dish_under_a_sun_overhead():
    """The dish of the default target opens up (+z) from (0.3, -0.75, 0.2), z = 0.2 + 0.09 (r / 0.4)^2, below
    the bus's top (z = 0.45 over y in [-0.5, 0.5]): under a sun along body +z its rim at y > -0.5 lies in the
    bus's shadow, its outer part in the open."""
    shadow = ShadowMap(build_spacecraft(), np.array([0.0, 0.0, 1.0]))
    rim = np.array([[0.3, y, 0.2 + 0.09 * ((y + 0.75) / 0.4) ** 2] for y in (-0.42, -0.95)])
    assert shadow(rim, np.ones(2)).tolist() == [True, False]
    legacy = ShadowMap(build_spacecraft("legacy"), np.array([0.0, 0.0, 1.0]))  # its dish hangs over its bus top
    under_dish, open_sky = [0.45, 0.2, 0.55], [-0.4, -0.35, 0.55]
    assert legacy(np.array([under_dish, open_sky]), np.ones(2)).tolist() == [True, False]


def test_poses_are_valid_and_ranges_span_the_configured_span():
    cfg = SynthConfig(frames=40, range_min=2.5, range_max=9.0)
    diameter = build_spacecraft().diameter
    ranges, profiles = [], set()
    for index in range(30):
        traj = make_trajectory(np.random.default_rng(index), cfg, diameter)
        assert np.allclose(np.einsum("fji,fjk->fik", traj.R, traj.R), np.eye(3), atol=1e-9)
        assert np.allclose(np.linalg.det(traj.R), 1.0)
        assert np.all(traj.t[:, 2] > 0)
        r = np.linalg.norm(traj.t, axis=1)
        if traj.profile == "approach":
            assert np.all(np.diff(r) <= 1e-9)
        ranges.append(r)
        profiles.add(traj.profile)
    r = np.concatenate(ranges) / diameter
    assert profiles == {"approach", "retreat", "fly_around"}
    assert r.min() >= 2.5 - 1e-9 and r.max() <= 9.0 + 1e-9
    assert r.min() < 3.0 and r.max() > 8.0  # near and far are both reached


def test_written_quaternions_are_unit_with_non_negative_w(tmp_path):
    root = generate(tmp_path / "d", "spark", seed=2, workers=1, progress=False, **SMALL)
    rows = [row for split in SPLITS for row in csv.DictReader((root / split / f"{split}.csv").open())]
    q = np.array([[float(r[c]) for c in ("Qx", "Qy", "Qz", "Qw")] for r in rows])
    t = np.array([[float(r[c]) for c in ("Tx", "Ty", "Tz")] for r in rows])
    assert len(rows) == 18 and is_unit(q, 1e-9).all() and np.all(q[:, 3] >= 0) and np.all(t[:, 2] > 0)
    # 14 keypoints: the bus's 8 corners, the wing's 2 outer corners, the feed tip and 3 antenna tips
    assert all(len(r["visibility"]) == 14 and set(r["visibility"]) <= {"0", "1"} for r in rows)


def test_hard_frames_come_at_the_configured_rate_and_look_hard():
    rng = np.random.default_rng(0)
    kinds = [k for _ in range(60) for k in hard_schedule(rng, 100, 0.2, 0.5)]
    assert abs(sum(k != "" for k in kinds) / len(kinds) - 0.2) < 0.01
    assert 0.4 < kinds.count(ECLIPSE) / (kinds.count(ECLIPSE) + kinds.count(GLARE)) < 0.6
    assert hard_schedule(rng, 100, 0.0, 0.5) == [""] * 100

    cfg = SynthConfig(seed=1, frames=12, width=320, height=180, hard_rate=0.5, earth_rate=0.0, exposure_jitter=0.0)
    dark, lit, glare, normal = [], [], [], []
    for index in range(3):
        renderer = SequenceRenderer(cfg, index)
        assert sum(k != "" for k in renderer.hard) == 6  # floor(0.5 * 12 + u) is 6 for any u in [0, 1)
        for frame in renderer:
            mask = frame.layer.full_mask(cfg.width, cfg.height)
            level = frame.image[mask].mean() if mask.any() else None
            (dark if frame.hard == ECLIPSE else lit if frame.hard == "" else []).append(level)
            (glare if frame.hard == GLARE else normal if frame.hard == "" else []).append(frame.image.mean())
    dark, lit = [v for v in dark if v is not None], [v for v in lit if v is not None]
    assert dark and lit and max(dark) < 0.5 * np.median(lit)
    assert glare and min(glare) > np.median(normal) + 5


@pytest.mark.parametrize("fmt", ["spark", "spades", "bop"])
def test_each_layout_writes_its_files(tmp_path, fmt):
    root = generate(tmp_path / fmt, fmt, seed=4, workers=1, progress=False, **SMALL)
    splits = json.loads((root / "splits.json").read_text())
    assert sorted(sum(splits.values(), [])) == ["seq_000", "seq_001", "seq_002"] and all(splits[s] for s in SPLITS)
    cam = json.loads((root / "camera.json").read_text())
    assert cam["Nu"] == 320 and cam["Nv"] == 180 and len(cam["distCoeffs"]) == 5
    assert np.allclose(cam["cameraMatrix"], [[314.65, 0.0, 160.0], [0.0, 314.65, 90.0], [0.0, 0.0, 1.0]])
    kp = json.loads((root / "keypoints.json").read_text())
    # The diameter: from the wing's outer -x corner (-0.6, 1.847, 0.681) to the far rim of the dish (0.45, -1.12, 0.29)
    assert len(kp["keypoints_3d"]) == len(kp["names"]) == 14 and kp["diameter"] == pytest.approx(3.17, abs=0.01)
    card = json.loads((root / "dataset_card.json").read_text())
    assert card["format"] == fmt and card["seed"] == 4 and card["splits"] == splits
    assert set(card["config"]) == set(SynthConfig.model_fields) and card["counts"]["frames"] == 18
    depth = np.array([f.t[2] for s in read_dataset(root, fmt, "test").sequences for f in s.frames])
    third = (depth.max() + 1e-5 - depth.min()) / 3  # WDR-6D's bins over the split the evaluation would score
    np.testing.assert_allclose(card["depth_bins_m"]["test"]["medium"], [depth.min() + third, depth.min() + 2 * third])
    frames = [f"{i:06d}.jpg" for i in range(6)]
    for split in SPLITS:
        for seq in splits[split]:
            if fmt == "spark":
                images = [root / split / "images" / seq / f for f in frames]
            elif fmt == "spades":
                images = [root / split / seq / "images" / f for f in frames]
                lines = (root / split / seq / "labels.csv").read_text().splitlines()
                assert lines[0] == "filename,Tx,Ty,Tz,Qx,Qy,Qz,Qw,visibility"
                assert [line.split(",")[0] for line in lines[1:]] == frames
            else:
                images = [root / "scenes" / seq / "rgb" / f for f in frames]
                gt = json.loads((root / "scenes" / seq / "scene_gt.json").read_text())
                cams = json.loads((root / "scenes" / seq / "scene_camera.json").read_text())
                assert list(gt) == list(cams) == [str(i) for i in range(6)]
                R = np.array(gt["0"][0]["cam_R_m2c"]).reshape(3, 3)
                assert np.allclose(R @ R.T, np.eye(3)) and gt["0"][0]["obj_id"] == 1
                assert gt["0"][0]["cam_t_m2c"][2] > 5000  # millimetres: the target is metres away
                assert np.allclose(cams["0"]["cam_K"], [314.65, 0.0, 160.0, 0.0, 314.65, 90.0, 0.0, 0.0, 1.0])
            assert all(cv2.imread(str(p)).shape == (180, 320, 3) for p in images)
        if fmt == "spark":
            lines = (root / split / f"{split}.csv").read_text().splitlines()
            assert lines[0] == "sequence,filename,Tx,Ty,Tz,Qx,Qy,Qz,Qw,visibility"
            assert [tuple(line.split(",")[:2]) for line in lines[1:]] == [(s, f) for s in splits[split] for f in frames]
        if fmt == "bop":
            listed = (root / f"{split}.txt").read_text().splitlines()
            assert listed == [f"scenes/{s}/rgb/{f}" for s in splits[split] for f in frames]
    if fmt == "bop":
        info = json.loads((root / "models" / "models_info.json").read_text())["1"]
        assert info["diameter"] == pytest.approx(kp["diameter"] * 1000)
        # y: from the dish's rim (mast root -0.5, out 0.25, radius 0.4) to the wing's tip (hinge 0.62, 1.3 m
        # canted 20 deg, the far edge of its 0.03 m thickness)
        tip = 0.62 + 1.3 * np.cos(np.radians(20)) + 0.015 * np.sin(np.radians(20))
        assert info["min_y"] == pytest.approx(-1150.0) and info["size_y"] == pytest.approx(1000 * (tip + 1.15))
    assert not list(root.rglob("*.tmp-*")) and not list(root.parent.glob(f".{root.name}.*"))


def test_labels_agree_between_layouts(tmp_path):
    spades = generate(tmp_path / "s", "spades", seed=8, workers=1, progress=False, **SMALL)
    bop = generate(tmp_path / "b", "bop", seed=8, workers=1, progress=False, **SMALL)
    split = "train"
    seq = json.loads((spades / "splits.json").read_text())[split][0]
    rows = list(csv.DictReader((spades / split / seq / "labels.csv").open()))
    gt = json.loads((bop / "scenes" / seq / "scene_gt.json").read_text())
    for i, row in enumerate(rows):
        t = np.array([float(row[c]) for c in ("Tx", "Ty", "Tz")])
        np.testing.assert_allclose(np.array(gt[str(i)][0]["cam_t_m2c"]) / 1000.0, t, atol=1e-9)


def test_splits_are_deterministic_disjoint_and_never_empty():
    s = assign_splits(20, 0, (0.7, 0.15, 0.15))
    assert [len(s[k]) for k in SPLITS] == [14, 3, 3]
    assert sorted(sum(s.values(), [])) == [f"seq_{i:03d}" for i in range(20)]
    assert s == assign_splits(20, 0, (0.7, 0.15, 0.15)) and s != assign_splits(20, 1, (0.7, 0.15, 0.15))
    assert [len(assign_splits(3, 0, (0.7, 0.15, 0.15))[k]) for k in SPLITS] == [1, 1, 1]
    assert [len(assign_splits(1, 0, (0.7, 0.15, 0.15))[k]) for k in SPLITS] == [1, 0, 0]


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [({"width": 0}, "width"), ({"frames": -1}, "frames"), ({"format": "coco"}, "format"),
     ({"range_min": 5.0, "range_max": 3.0}, "range_min"), ({"hard_rate": 1.5}, "hard_rate"),
     ({"focal": -1.0}, "focal"), ({"jpeg_quality": 101}, "jpeg_quality")],
)
def test_bad_parameters_name_themselves(kwargs, message):
    with pytest.raises(ValueError, match=message):
        SynthConfig(**kwargs)


def test_bad_generate_arguments(tmp_path):
    with pytest.raises(ValueError, match="workers"):
        generate(tmp_path / "w", "spades", workers=0, **SMALL)
    with pytest.raises(ValueError, match="unknown generator parameter.*colour"):
        generate(tmp_path / "u", "spades", colour="red", **SMALL)
    (tmp_path / "full").mkdir()
    (tmp_path / "full" / "x").write_text("x")
    with pytest.raises(InputError, match="exists and is not empty; pass --overwrite"):
        generate(tmp_path / "full", "spades", **SMALL)


def test_a_crash_leaves_no_dataset_that_looks_complete(tmp_path, monkeypatch):
    real = generator.render_sequence_to
    calls = []

    def flaky(*args):
        calls.append(args[1])
        if len(calls) == 2:
            raise RuntimeError("disk on fire")
        return real(*args)

    monkeypatch.setattr(generator, "render_sequence_to", flaky)
    with pytest.raises(RuntimeError, match="disk on fire"):
        generate(tmp_path / "d", "spades", workers=1, progress=False, **SMALL)
    assert not list(tmp_path.iterdir())  # neither the dataset nor its temporary folder


def test_cli_flags_reach_the_dataset(tmp_path, capsys):
    parser = argparse.ArgumentParser()
    add_cli_arguments(parser)
    args = parser.parse_args(["--out", str(tmp_path / "cli"), "--format", "bop", "--sequences", "3", "--frames", "2",
                              "--width", "320", "--height", "180", "--hard-rate", "0.5", "--focal", "300",
                              "--tumble-rate-deg-s", "1", "2", "--target", "legacy", "--workers", "1", "--quiet"])
    out = run_from_args(args)
    card = json.loads((out / "dataset_card.json").read_text())
    assert card["config"]["hard_rate"] == 0.5 and card["config"]["tumble_rate_deg_s"] == [1.0, 2.0]
    # the legacy target: 8 bus corners, 4 wing tips and the antenna tip, 5.18 m across
    assert card["config"]["target"] == "legacy" and card["keypoints"]["count"] == 13
    assert card["diameter_m"] == pytest.approx(5.18, abs=0.01)
    assert card["camera"]["cameraMatrix"][0][0] == 300.0 and (out / "test.txt").is_file()
    assert str(out) in capsys.readouterr().out


def test_benchmark_smoke_test_runs():
    proc = subprocess.run([sys.executable, str(ROOT / "benchmarks" / "synth_speed.py"), "--smoke-test"],
                          capture_output=True, text=True, timeout=300, cwd=ROOT)
    assert proc.returncode == 0, proc.stderr
    assert "frames/s" in proc.stdout and "2 x 3 frames at 320x180" in proc.stdout


@pytest.mark.parametrize(
    ("changes", "message"),
    [({"fly_around_deg": [1.0, 2.0, 3.0]}, r"fly_around_deg: tuple should have at most 2 items"),
     ({"split_fractions": [0.5, 0.5]}, r"split_fractions: too few items \(no item 2\)"),
     ({"split_fractions": [0.5, 0.4, 0.2]}, r"split_fractions: must sum to 1"),
     ({"nutation_deg": [40.0, 5.0]}, r"nutation_deg: must be \(low, high\) with low <= high"),
     ({"profiles": ["orbit"]}, r"profiles\.0: 'orbit' is not one of 'approach', 'retreat' or 'fly_around'"),
     ({"sequences": True}, r"sequences: expected an integer, got bool True")],
)
def test_fixed_length_and_ranged_parameters_are_checked(changes, message):
    with pytest.raises(ValueError, match="^generator parameters: " + message):
        SynthConfig().replace(**changes)


def test_too_few_sequences_warn_at_generation_and_name_the_empty_split(tmp_path):
    with pytest.warns(UserWarning, match=r"2 sequence\(s\) leave the test split\(s\) empty"):
        generate(tmp_path / "two", "spades", sequences=2, frames=2, width=160, height=120, progress=False)
    with pytest.raises(DatasetError, match=r"the 'test' split is empty \(dataset_card\.json lists no sequence"):
        read_dataset(tmp_path / "two", "spades", "test")
    assert len(read_dataset(tmp_path / "two", "spades", "val").sequences) == 1
