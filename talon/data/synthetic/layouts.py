"""Writers of the three published layouts (SPARK stream-2, SPADES, SwissCube / BOP) and of the files common
to all (`camera.json`, `keypoints.json`, `splits.json`). Every file is written atomically.

Floats are written with `repr` (shortest round-trip), so labels agree across layouts exactly, except for
BOP's conversion to millimetres. Sequence ids are `seq_000`, ...; frame files `000000.jpg`, ... per sequence.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from talon.data.synthetic.spacecraft import Spacecraft
from talon.geometry.camera import Camera
from talon.storage.files import atomic_write_json, atomic_write_text

SPLITS = ("train", "val", "test")
POSE_COLUMNS = "Tx,Ty,Tz,Qx,Qy,Qz,Qw,visibility"
BOP_OBJ_ID = 1
MM = 1000.0


@dataclass(frozen=True)
class SequenceLabels:
    """Labels of one sequence: `R (F, 3, 3)`, `t (F, 3)` metres, `q (F, 4)` xyzw (w >= 0), `visibility (F, K)`
    bool, and the card's facts about it (`summary`)."""

    sequence: str
    R: np.ndarray
    t: np.ndarray
    q: np.ndarray
    visibility: np.ndarray
    summary: dict


def sequence_id(index: int) -> str:
    return f"seq_{index:03d}"


def frame_name(index: int) -> str:
    return f"{index:06d}.jpg"


def image_path(root: Path, fmt: str, split: str, sequence: str, frame: int) -> Path:
    """Where frame `frame` of `sequence` (in `split`) goes in layout `fmt`."""
    if fmt == "spark":
        return root / split / "images" / sequence / frame_name(frame)
    if fmt == "spades":
        return root / split / sequence / "images" / frame_name(frame)
    return root / "scenes" / sequence / "rgb" / frame_name(frame)


def _f(x: float) -> str:
    return repr(float(x))


def _pose_row(labels: SequenceLabels, i: int) -> str:
    vis = "".join("1" if v else "0" for v in labels.visibility[i])
    return ",".join([*map(_f, labels.t[i]), *map(_f, labels.q[i]), vis])


def write_common(root: Path, camera: Camera, craft: Spacecraft, splits: dict[str, list[str]]) -> None:
    atomic_write_json(root / "camera.json", camera.to_json())
    atomic_write_json(root / "keypoints.json", {"keypoints_3d": craft.keypoints.tolist(), "names": list(craft.names),
                                         "diameter": craft.diameter})
    atomic_write_json(root / "splits.json", splits)


def write_spark(root: Path, splits: dict[str, list[str]], labels: dict[str, SequenceLabels], camera: Camera,
                craft: Spacecraft) -> None:
    """`<split>/<split>.csv`: one row per frame, ordered by sequence then frame."""
    for split in SPLITS:
        lines = [f"sequence,filename,{POSE_COLUMNS}"]
        for seq in splits[split]:
            lab = labels[seq]
            lines += [f"{seq},{frame_name(i)},{_pose_row(lab, i)}" for i in range(len(lab.t))]
        atomic_write_text(root / split / f"{split}.csv", "\n".join(lines) + "\n")


def write_spades(root: Path, splits: dict[str, list[str]], labels: dict[str, SequenceLabels], camera: Camera,
                 craft: Spacecraft) -> None:
    """`<split>/<sequence>/labels.csv` per sequence."""
    for split in SPLITS:
        for seq in splits[split]:
            lab = labels[seq]
            lines = [f"filename,{POSE_COLUMNS}"] + [f"{frame_name(i)},{_pose_row(lab, i)}" for i in range(len(lab.t))]
            atomic_write_text(root / split / seq / "labels.csv", "\n".join(lines) + "\n")


def write_bop(root: Path, splits: dict[str, list[str]], labels: dict[str, SequenceLabels], camera: Camera,
              craft: Spacecraft) -> None:
    """`scenes/<sequence>/scene_gt.json` (row-major `cam_R_m2c`, `cam_t_m2c` in mm), `scene_camera.json`,
    `models/models_info.json` (mm box and diameter), a PLY mesh, and `<split>.txt` image lists."""
    K = [float(k) for k in camera.K.ravel()]
    for lab in labels.values():
        scene = root / "scenes" / lab.sequence
        gt = {str(i): [{"cam_R_m2c": [float(r) for r in lab.R[i].ravel()],
                        "cam_t_m2c": [float(x) * MM for x in lab.t[i]], "obj_id": BOP_OBJ_ID}]
              for i in range(len(lab.t))}
        atomic_write_json(scene / "scene_gt.json", gt)
        cams = {str(i): {"cam_K": K, "depth_scale": 1.0} for i in range(len(lab.t))}
        atomic_write_json(scene / "scene_camera.json", cams)
    verts = craft.mesh.vertices * MM
    lo, hi = verts.min(axis=0), verts.max(axis=0)
    info = {"diameter": craft.diameter * MM, **{f"min_{a}": float(v) for a, v in zip("xyz", lo, strict=True)},
            **{f"size_{a}": float(v) for a, v in zip("xyz", hi - lo, strict=True)}}
    atomic_write_json(root / "models" / "models_info.json", {str(BOP_OBJ_ID): info})
    atomic_write_text(root / "models" / f"obj_{BOP_OBJ_ID:06d}.ply", _ply(craft))
    for split in SPLITS:
        lines = [f"scenes/{seq}/rgb/{frame_name(i)}" for seq in splits[split] for i in range(len(labels[seq].t))]
        atomic_write_text(root / f"{split}.txt", "".join(line + "\n" for line in lines))


def _ply(craft: Spacecraft) -> str:
    """ASCII PLY of the mesh in millimetres (BOP's model unit); padded polygon indices are de-duplicated."""
    mesh = craft.mesh
    polys = [list(dict.fromkeys(face.tolist())) for face in mesh.faces]
    header = ["ply", "format ascii 1.0", f"element vertex {len(mesh.vertices)}", "property float x",
              "property float y", "property float z", f"element face {len(polys)}",
              "property list uchar int vertex_indices", "end_header"]
    body = [" ".join(f"{v * MM:.6f}" for v in p) for p in mesh.vertices]
    body += [" ".join(map(str, [len(p), *p])) for p in polys]
    return "\n".join(header + body) + "\n"


WRITERS = {"spark": write_spark, "spades": write_spades, "bop": write_bop}


def write_layout(root: Path, fmt: str, camera: Camera, craft: Spacecraft, splits: dict[str, list[str]],
                 labels: dict[str, SequenceLabels]) -> None:
    """All label files of layout `fmt`, plus the common ones (the images are written by the sequence workers)."""
    write_common(root, camera, craft, splits)
    WRITERS[fmt](root, splits, labels, camera, craft)
