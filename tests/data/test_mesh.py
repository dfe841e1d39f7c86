"""A target the user brings (`talon synth --mesh`): an asymmetric assembly of boxes written here as OBJ, PLY,
STL and GLB, rendered in every layout with keypoints given and sampled, its labels checked against a
projection computed here; its materials, sides and units; and bad meshes refused before anything is written."""

from __future__ import annotations

import csv
import json
import re
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch
import trimesh
from scipy.spatial.transform import Rotation

from talon.cli.main import main as talon_main
from talon.config.schema import load_config
from talon.data.clips import ClipLoader, train_clips
from talon.data.dense import decode_dense, dense_path
from talon.data.formats import read_dataset
from talon.data.shards import ShardSpec, keypoint_model, write_shards
from talon.data.synthetic import SynthConfig
from talon.data.synthetic.materials import MATERIALS
from talon.data.synthetic.mesh import load_mesh_target
from talon.model.checkpoint import TrainState, save_checkpoint
from talon.model.talon import build_model
from talon.train.loop import rng_state
from talon.train.optim import build_optimizer, build_scheduler
from talon.train.step import optimizer_step

# (centre, size, colour sRGB) in millimetres: a bus, an arm out along +x, a mast up from one corner, a fin at -y,
# each appendage sunk 50 mm into the bus (no two faces share a plane).
BOXES = [((0, 0, 0), (800, 600, 500), (1.0, 0.84, 0.0)),  # gold
         ((875, 100, 0), (1050, 100, 80), (0.95, 0.95, 0.95)),  # white: x from 350 to 1400
         ((-250, -200, 425), (120, 120, 450), (0.02, 0.02, 0.02)),  # black: z from 200 to 650
         ((-100, -425, -100), (300, 350, 60), (0.05, 0.1, 0.35))]  # navy: y from -600 to -250
EXPECTED_MATERIALS = ["mli_gold", "white_paint", "black_anodised", "solar_cell"]
GIVEN = {"arm_tip_top": (1400, 150, 40), "arm_tip_bottom": (1400, 50, -40), "mast_top": (-190, -140, 650),
         "fin_corner": (50, -600, -70), "bus_corner": (-400, 300, -250), "bus_top": (400, -300, 250)}  # corners, mm
# Outward quads of a unit cube whose corner (i, j, k) is vertex 4 i + 2 j + k (x, y, z bits).
QUADS = [(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4), (1, 5, 7, 3)]
SIZE = ["--sequences", "3", "--frames", "2", "--width", "160", "--height", "120", "--range-min", "2.5",
        "--range-max", "3", "--earth-rate", "0", "--hard-rate", "0", "--workers", "1", "--quiet"]


def _corners(centre, size) -> np.ndarray:
    """`(8, 3)` corners of a box, vertex 4 i + 2 j + k at the (i, j, k) end of each axis."""
    bits = np.array([[i, j, k] for i in (0, 1) for j in (0, 1) for k in (0, 1)], float)
    return np.asarray(centre, float) + (bits - 0.5) * np.asarray(size, float)


def _write_obj(path: Path, unit: float) -> Path:
    """The assembly as OBJ quads, one MTL material per box (the fin's named after the renderer's solar cells)."""
    lines, mtl = [f"mtllib {path.stem}.mtl"], []
    for b, (centre, size, colour) in enumerate(BOXES):
        lines += [f"v {x * unit} {y * unit} {z * unit}" for x, y, z in _corners(centre, size)]
        name = "solar_cell" if b == 3 else f"paint{b}"
        mtl += [f"newmtl {name}", f"Kd {colour[0]} {colour[1]} {colour[2]}"]
        lines += [f"usemtl {name}"] + ["f " + " ".join(str(8 * b + i + 1) for i in quad) for quad in QUADS]
    path.with_suffix(".mtl").write_text("\n".join(mtl) + "\n")
    path.write_text("\n".join(lines) + "\n")
    return path


def _write_ply(path: Path, unit: float, colours: bool = True) -> Path:
    """The assembly as an ASCII PLY of triangles (two per quad), with face colours (trimesh 5.2 reads face
    colours of triangles, not of quads)."""
    head = ["ply", "format ascii 1.0", f"element vertex {8 * len(BOXES)}", "property float x", "property float y",
            "property float z", f"element face {12 * len(BOXES)}", "property list uchar int vertex_indices"]
    head += ["property uchar red", "property uchar green", "property uchar blue"] if colours else []
    body = [" ".join(str(v * unit) for v in p) for centre, size, _ in BOXES for p in _corners(centre, size)]
    for b, (_, _, colour) in enumerate(BOXES):
        rgb = [str(round(255 * c)) for c in colour] if colours else []
        body += [" ".join(["3", *(str(8 * b + i) for i in tri), *rgb])
                 for a, b1, c, d in QUADS for tri in ((a, b1, c), (a, c, d))]
    path.write_text("\n".join([*head, "end_header", *body]) + "\n")
    return path


def _write_stl(path: Path, unit: float) -> Path:
    """The assembly as an ASCII STL: two triangles per quad."""
    lines = ["solid assembly"]
    for centre, size, _ in BOXES:
        corners = _corners(centre, size) * unit
        for a, b, c, d in QUADS:
            for tri in ((a, b, c), (a, c, d)):
                lines += ["facet normal 0 0 0", "outer loop", *(f"vertex {' '.join(map(str, corners[i]))}"
                                                               for i in tri), "endloop", "endfacet"]
    path.write_text("\n".join([*lines, "endsolid assembly"]) + "\n")
    return path


def _vertices(unit: float) -> np.ndarray:
    return np.concatenate([_corners(centre, size) for centre, size, _ in BOXES]) * unit


def _project(points: np.ndarray, K: np.ndarray, R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Pinhole `K @ (R p + t)`, divided by depth: pixel centres at integers (OpenCV)."""
    cam = points @ R.T + t
    uv = cam @ K.T
    return uv[:, :2] / uv[:, 2:]


def _poses(root: Path, fmt: str) -> list[tuple[Path, np.ndarray, np.ndarray, str | None]]:
    """Every written frame: image path, R, t (metres) and the visibility string (None in BOP), from the files."""
    out = []
    if fmt == "bop":
        for scene in sorted((root / "scenes").iterdir()):
            for key, (obj,) in json.loads((scene / "scene_gt.json").read_text()).items():
                R = np.array(obj["cam_R_m2c"]).reshape(3, 3)  # row-major
                out.append((scene / "rgb" / f"{int(key):06d}.jpg", R, np.array(obj["cam_t_m2c"]) / 1000.0, None))
        return out
    for split in ("train", "val", "test"):
        files = [root / split / f"{split}.csv"] if fmt == "spark" else sorted((root / split).glob("*/labels.csv"))
        for file in files:
            for row in csv.DictReader(file.open()):
                seq = row.get("sequence") or file.parent.name
                image = (root / split / "images" / seq if fmt == "spark" else file.parent / "images") / row["filename"]
                R = Rotation.from_quat([float(row[c]) for c in ("Qx", "Qy", "Qz", "Qw")]).as_matrix()
                out.append((image, R, np.array([float(row[c]) for c in ("Tx", "Ty", "Tz")]), row["visibility"]))
    return out


def _silhouette(K: np.ndarray, R: np.ndarray, t: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """The assembly's mask drawn here: the convex hull of each box's projected corners, filled."""
    mask = np.zeros(shape, np.uint8)
    for centre, size, _ in BOXES:
        uv = _project(_corners(centre, size) / 1000.0, K, R, t)
        hull = cv2.convexHull(np.round(uv * 16).astype(np.int32))
        cv2.fillConvexPoly(mask, hull, 1, lineType=cv2.LINE_8, shift=4)
    return mask.astype(bool)


@pytest.mark.parametrize("given", [True, False], ids=["given", "sampled"])
@pytest.mark.parametrize("fmt", ["spark", "spades", "bop"])
def test_a_mesh_target_is_drawn_and_labelled_where_a_projection_computed_here_puts_it(tmp_path, fmt, given):
    if given:  # PLY and keypoints in millimetres
        mesh, scale = _write_ply(tmp_path / "craft.ply", 1.0), 0.001
        (tmp_path / "kp.json").write_text(json.dumps(GIVEN))
        extra = ["--keypoints", str(tmp_path / "kp.json")]
    else:  # OBJ in metres, keypoints sampled
        mesh, scale, extra = _write_obj(tmp_path / "craft.obj", 0.001), 1.0, []
    root = tmp_path / "data"
    assert talon_main(["synth", "--out", str(root), "--format", fmt, "--mesh", str(mesh), "--scale", str(scale),
                       "--dense", *extra, *SIZE]) == 0
    model = json.loads((root / "keypoints.json").read_text())
    points = np.array(model["keypoints_3d"])
    vertices = _vertices(0.001)
    if given:
        assert model["names"] == list(GIVEN)
        np.testing.assert_allclose(points, np.array(list(GIVEN.values())) / 1000, atol=1e-12)
    else:
        assert model["names"] == [f"kp_{i:02d}" for i in range(11)]
        # Farthest-point sampling: distinct vertices, the first the farthest from their centroid, and no vertex
        # farther from every keypoint than the two nearest keypoints are from each other.
        unique = np.unique(vertices, axis=0)
        assert all(np.isclose(unique, p, atol=1e-12).all(axis=1).any() for p in points)
        far = unique[np.linalg.norm(unique - unique.mean(0), axis=1).argmax()]
        np.testing.assert_allclose(points[0], far, atol=1e-12)
        separation = min(np.linalg.norm(a - b) for i, a in enumerate(points) for b in points[i + 1:])
        cover = np.linalg.norm(unique[:, None] - points[None], axis=-1).min(axis=1).max()
        assert separation > 0 and cover <= separation + 1e-12
    # The diameter: the largest distance between two corners of the assembly.
    diameter = max(np.linalg.norm(a - b) for a in vertices for b in vertices)
    assert model["diameter"] == pytest.approx(diameter)

    K = np.array(json.loads((root / "camera.json").read_text())["cameraMatrix"])
    poses = _poses(root, fmt)
    assert len(poses) == 6
    frames = {} if fmt == "bop" else {f.image: f for s in ("train", "val", "test")
                                      for seq in read_dataset(root, fmt, s).sequences for f in seq.frames}
    for image, R, t, visibility in poses:
        uv = _project(points, K, R, t)
        _, coverage = decode_dense(cv2.imread(str(dense_path(image)), cv2.IMREAD_UNCHANGED))
        drawn, expected = coverage > 0.5, _silhouette(K, R, t, coverage.shape)
        assert drawn.sum() > 500 and (drawn & expected).sum() / (drawn | expected).sum() > 0.97  # pixels = label
        if fmt == "bop":  # its reader's keypoints are the corners of the model's box, checked below
            continue
        np.testing.assert_allclose(frames[image].keypoints_2d, uv, atol=1e-6)
        near = cv2.dilate(drawn.astype(np.uint8), np.ones((5, 5), np.uint8)) > 0
        for k in np.flatnonzero([v == "1" for v in visibility]):
            u, v = np.rint(uv[k]).astype(int)
            assert near[v, u], f"visible keypoint {model['names'][k]} at {uv[k]} is off the drawn craft"
    if fmt == "bop":  # the model in millimetres, and the reader's keypoints: the corners of its box
        ply = trimesh.load(root / "models" / "obj_000001.ply", process=False)
        np.testing.assert_allclose(np.unique(ply.vertices, axis=0), np.unique(vertices * 1000, axis=0), atol=1e-3)
        lo, hi = vertices.min(0), vertices.max(0)
        box = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
        first = read_dataset(root, "bop", "train").sequences[0].frames[0]
        _, R, t, _ = next(p for p in poses if p[0] == first.image)
        np.testing.assert_allclose(first.keypoints_2d, _project(box, K, R, t), atol=1e-6)


@pytest.mark.parametrize("writer", [_write_obj, _write_ply, _write_stl, "glb"],
                         ids=["obj", "ply", "stl", "glb"])
def test_every_format_gives_the_same_closed_assembly_wound_outwards(tmp_path, writer):
    if writer == "glb":  # an exporter that is not this project's
        path = tmp_path / "craft.glb"
        trimesh.load(_write_ply(tmp_path / "source.ply", 1.0)).export(path)
    else:
        path = writer(tmp_path / f"craft.{writer.__name__[-3:]}", 1.0)
    craft = load_mesh_target(path, scale=0.001)
    np.testing.assert_allclose(np.unique(craft.mesh.vertices, axis=0), np.unique(_vertices(0.001), axis=0),
                               atol=1e-9)
    assert len(craft.mesh.faces) == 12 * len(BOXES) and not craft.mesh.two_sided.any()
    # Outwards: every triangle's normal points away from the centre of the box whose surface holds it.
    centres, sizes = (np.array([box[i] for box in BOXES]) / 1000 for i in (0, 1))  # (4, 3) each
    tri = craft.mesh.vertices[craft.mesh.faces].mean(axis=1)  # (F, 3) centroids
    offset = np.abs(tri[:, None] - centres[None]) - sizes[None] / 2  # (F, 4, 3): <= 0 inside, 0 on a face's plane
    on_surface = np.all(offset <= 1e-9, axis=2) & np.any(np.abs(offset) <= 1e-9, axis=2)  # (F, 4)
    assert np.all(on_surface.sum(axis=1) == 1)
    owner = on_surface.argmax(axis=1)
    assert np.all(np.einsum("fi,fi->f", craft.mesh.normals, tri - centres[owner]) > 0)
    if writer != _write_stl:  # STL holds no colour: every face gets the default
        expected = [MATERIALS.index(EXPECTED_MATERIALS[b]) for b in owner]
        assert craft.mesh.material.tolist() == expected
    else:
        assert set(craft.mesh.material.tolist()) == {MATERIALS.index("white_paint")}


def test_an_open_mesh_without_colours_is_two_sided_and_white(tmp_path):
    path = tmp_path / "sheet.ply"
    path.write_text("\n".join(["ply", "format ascii 1.0", "element vertex 5", *(f"property float {a}" for a in "xyz"),
                               "element face 2", "property list uchar int vertex_indices", "end_header",
                               "-1 -1 0", "1 -1 0", "1 1 0", "-1 1 0", "0 0 0.5", "3 0 1 4", "3 1 2 4"]) + "\n")
    craft = load_mesh_target(path, num_keypoints=4)
    assert craft.mesh.two_sided.all() and set(craft.mesh.material.tolist()) == {MATERIALS.index("white_paint")}
    assert craft.diameter == pytest.approx(np.sqrt(8.0))  # (-1, -1) to (1, 1); (-1, 1) belongs to no face
    assert len(craft.keypoints) == 4


def _bad_cases(tmp: Path) -> dict[str, tuple[list[str], str]]:
    """Case name -> (extra `talon synth` flags, what the error must say)."""
    head = ["ply", "format ascii 1.0", "element vertex {n}", *(f"property float {a}" for a in "xyz")]
    (tmp / "empty.ply").write_text("\n".join([*head, "element face 0", "property list uchar int vertex_indices",
                                              "end_header"]).format(n=0) + "\n")
    (tmp / "cloud.ply").write_text("\n".join([*head, "end_header", "0 0 0", "1 0 0", "0 1 0"]).format(n=3) + "\n")
    (tmp / "nan.obj").write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nv nan 0 1\nf 1 2 3\nf 1 2 4\n")
    (tmp / "craft.xyz").write_text("0 0 0\n")
    _write_obj(tmp / "good.obj", 0.001)
    (tmp / "far.json").write_text(json.dumps({"a": [0, 0, 0], "b": [1, 0, 0], "c": [0, 1, 0], "d": [12, 0, 0]}))
    return {"empty": (["--mesh", str(tmp / "empty.ply")], "empty.ply: the mesh is empty"),
            "no faces": (["--mesh", str(tmp / "cloud.ply")], "cloud.ply: the mesh has no faces"),
            "non-finite": (["--mesh", str(tmp / "nan.obj")], r"nan.obj: 1 of its 4 vertices are not finite"),
            "far keypoints": (["--mesh", str(tmp / "good.obj"), "--keypoints", str(tmp / "far.json")],
                              r"far.json: keypoint 'd' at \[12.0, 0.0, 0.0\] m lies 10.6 m outside the bounds of "
                              r".*good.obj, more than its diameter"),
            "unknown format": (["--mesh", str(tmp / "craft.xyz")], r"craft.xyz: unknown mesh format '.xyz'"),
            "missing": (["--mesh", str(tmp / "none.ply")], "none.ply: no such mesh file"),
            "keypoints without mesh": (["--keypoints", str(tmp / "far.json")], "keypoints: .*it needs mesh")}


@pytest.mark.parametrize("case", ["empty", "no faces", "non-finite", "far keypoints", "unknown format", "missing",
                                  "keypoints without mesh"])
def test_a_bad_mesh_is_one_clear_error_and_nothing_is_written(tmp_path, capsys, case):
    inputs = tmp_path / "inputs"
    inputs.mkdir()
    flags, message = _bad_cases(inputs)[case]
    work = tmp_path / "work"
    work.mkdir()
    assert talon_main(["synth", "--out", str(work / "data"), *flags, *SIZE]) == 2
    err = capsys.readouterr().err
    assert err.startswith("talon synth: error: ") and len(err.strip().splitlines()) == 1, err
    assert re.search(message, err), err
    assert list(work.iterdir()) == []  # no dataset, no partial folder


def test_the_config_keeps_mesh_options_with_a_mesh():
    with pytest.raises(ValueError, match="mesh: is a target; craft='random'"):
        SynthConfig(craft="random", mesh="x.ply")
    with pytest.raises(ValueError, match="target: 'legacy' is an embedded target; mesh replaces it"):
        SynthConfig(target="legacy", mesh="x.ply")
    with pytest.raises(ValueError, match="scale: describes a mesh target"):
        SynthConfig(scale=0.001)
    with pytest.raises(ValueError, match="num_keypoints: describes a mesh target"):
        SynthConfig(num_keypoints=5)
    assert SynthConfig(mesh="x.ply", scale=0.001, num_keypoints=5).num_keypoints == 5


def test_a_mesh_dataset_shards_with_its_own_keypoint_model(tmp_path):
    """What trains, evaluates and serves starts from shards: they carry the mesh's keypoints."""
    mesh = _write_ply(tmp_path / "craft.ply", 1.0)
    root = tmp_path / "data"
    assert talon_main(["synth", "--out", str(root), "--mesh", str(mesh), "--scale", "0.001", *SIZE]) == 0
    train = read_dataset(root, "spades", "train")
    manifest = write_shards(train, tmp_path / "shards", ShardSpec(size=64), workers=1)
    model = keypoint_model(manifest)
    assert manifest["frames"] == train.num_frames and model.names == tuple(f"kp_{i:02d}" for i in range(11))
    written = json.loads((root / "keypoints.json").read_text())["keypoints_3d"]
    np.testing.assert_allclose(model.points, np.array(written))


def test_a_mesh_dataset_trains_and_evaluates_like_the_embedded_default(tmp_path):
    """The mesh's shards through the training step (`talon.train.step.optimizer_step`, what every Train worker
    runs): 12 steps at a rate of 1e-3 on one clip batch, the token loss off, lower its keypoint and heatmap loss
    by 15 % or more (2.61 -> 1.91 here); the checkpoint the loop writes evaluates with `talon evaluate` on the
    mesh's test split, with the mesh's 11 keypoints (the near-symmetry read-out included), through the pose
    pipeline `/v1/pose` serves."""
    mesh = _write_ply(tmp_path / "craft.ply", 1.0)
    root = tmp_path / "data"
    assert talon_main(["synth", "--out", str(root), "--mesh", str(mesh), "--scale", "0.001", *SIZE]) == 0
    shards = tmp_path / "shards"
    manifest = write_shards(read_dataset(root, "spades", "train"), shards, ShardSpec(size=32), workers=1)
    keypoints = keypoint_model(manifest)
    cfg = load_config("tiny_cpu", {"model.backbone.weights": None, "model.backbone.depth": 2,
                                   "model.adapter.depth": 1, "data.image_size": 32, "data.clip_len": 2,
                                   "optim.lr": 1e-3})
    clip = train_clips(shards, 2, (1,), 0, 0)[0]
    batch = ClipLoader(str(shards))({k: np.array([clip[k]]) for k in ("clip_id", "file", "frames", "counted")})
    torch.manual_seed(0)
    model = build_model(cfg.model, len(keypoints.names)).train()
    optimizer = build_optimizer(model, cfg.optim)
    losses = [optimizer_step(model, model, optimizer, batch, cfg, 0.0, None, "fp32", torch.device("cpu"))[0]
              .total.item() for _ in range(12)]
    assert losses[-1] < 0.85 * losses[0]
    scheduler = build_scheduler(optimizer, cfg.optim, 12)  # after the steps: it sets the warm-up's first rate
    checkpoint = save_checkpoint(tmp_path / "checkpoint", model, optimizer, scheduler, TrainState(), cfg,
                                 keypoints, [rng_state()])
    out = tmp_path / "evaluation"
    assert talon_main(["evaluate", "--model", str(checkpoint), "--data", str(root), "--format", "spades", "--split",
                       "test", "--no-mlflow", "--workdir", str(tmp_path), "--out", str(out)]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["frames"] == read_dataset(root, "spades", "test").num_frames > 0
    assert 0 <= summary["E_R_deg"] <= 180 and summary["near_turn"]["frames"] + summary["near_turn"]["failures"] == \
        summary["frames"]
    rows = list(csv.DictReader((out / "per_frame.csv").open()))
    assert len(rows) == summary["frames"]
