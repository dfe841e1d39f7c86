"""SwissCube / BOP: `<root>/<split>.txt` lists images (`scenes/<scene>/rgb/<id>.<ext>`; SwissCube's
`training.txt` / `validation.txt` / `testing.txt` also work), each scene has `scene_gt.json` (`cam_R_m2c`
row-major, `cam_t_m2c` in millimetres, `obj_id`) and `scene_camera.json` (`cam_K`). The keypoints are the 8
corners of the model's axis-aligned box from `models/models_info.json` (millimetres). Units and the row-major
rotation are converted here and nowhere else."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from talon.data.formats.base import Dataset, DatasetError, KeypointModel, Sequence, make_frame, read_json
from talon.geometry.box import CORNER_BITS, box_corners
from talon.geometry.camera import Camera, CameraError
from talon.geometry.rotations import from_bop, matrix_to_quat

SWISSCUBE_SPLIT_FILES = {"train": "training.txt", "val": "validation.txt", "test": "testing.txt"}
MM = 1e-3


def box_keypoints(models_info: Path, obj_id: int) -> KeypointModel:
    """The 8 corners of object `obj_id`'s axis-aligned box, in metres, ordered by (x, y, z) min/max."""
    info = read_json(models_info).get(str(obj_id))
    if info is None:
        raise DatasetError(f"{models_info}: no entry for obj_id {obj_id}")
    try:
        lo = np.array([info["min_x"], info["min_y"], info["min_z"]], np.float64)
        size = np.array([info["size_x"], info["size_y"], info["size_z"]], np.float64)
        diameter = float(info["diameter"]) * MM
    except KeyError as err:
        raise DatasetError(f"{models_info}: obj {obj_id}: missing key {err.args[0]!r}") from err
    corners = box_corners(lo, lo + size) * MM
    names = tuple(f"corner_{''.join('+' if b else '-' for b in c)}" for c in CORNER_BITS)
    return KeypointModel(points=corners, names=names, diameter=diameter)


def _split_file(root: Path, split: str) -> Path:
    for name in (f"{split}.txt", SWISSCUBE_SPLIT_FILES.get(split, "")):
        if name and (root / name).is_file():
            return root / name
    raise DatasetError(f"{root}: no split list {split}.txt" + (f" or {SWISSCUBE_SPLIT_FILES[split]}"
                                                              if split in SWISSCUBE_SPLIT_FILES else ""))


def _image_size(root: Path, first_image: Path) -> tuple[int, int, np.ndarray]:
    """Width, height and distortion: from `<root>/camera.json` when present, else the first image's header."""
    if (root / "camera.json").is_file():
        cam = Camera.from_json(root / "camera.json")
        return cam.width, cam.height, cam.dist
    img = cv2.imread(str(first_image), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise DatasetError(f"{first_image}: image not found or not decodable")
    return img.shape[1], img.shape[0], np.zeros(5)


def read(root: Path, split: str, obj_id: int = 1) -> Dataset:
    root = Path(root)
    keypoints = box_keypoints(root / "models" / "models_info.json", obj_id)
    list_file = _split_file(root, split)
    scenes: dict[Path, list[Path]] = {}
    for line in list_file.read_text().splitlines():
        if line.strip():
            image = root / line.strip()
            scenes.setdefault(image.parent.parent, []).append(image)
    if not scenes:
        raise DatasetError(f"{list_file}: no images listed")
    sequences = []
    for scene_dir, images in scenes.items():
        gt = read_json(scene_dir / "scene_gt.json")
        cams = read_json(scene_dir / "scene_camera.json")
        width, height, dist = _image_size(root, images[0])
        frames: list = []
        camera: Camera | None = None
        for i, image in enumerate(sorted(images, key=lambda p: int(p.stem))):
            key, where = str(int(image.stem)), f"{scene_dir / 'scene_gt.json'}: frame {image.stem}"
            objs = [o for o in gt.get(key, []) if int(o.get("obj_id", obj_id)) == obj_id]
            if not objs or key not in cams:
                raise DatasetError(f"{where}: no ground truth for obj_id {obj_id} or no camera entry")
            try:
                R = from_bop(objs[0]["cam_R_m2c"])
                t = np.asarray(objs[0]["cam_t_m2c"], np.float64).reshape(3) * MM
                K = np.asarray(cams[key]["cam_K"], np.float64).reshape(3, 3)
                camera = camera or Camera(K=K, width=width, height=height, dist=dist)
            except (KeyError, ValueError, CameraError) as err:
                raise DatasetError(f"{where}: {err}") from err
            if not np.allclose(K, camera.K):
                raise DatasetError(f"{where}: cam_K differs within the scene; one camera per sequence is supported")
            if abs(np.linalg.det(R) - 1.0) > 1e-3:
                raise DatasetError(f"{where}: cam_R_m2c is not a rotation (det {np.linalg.det(R):.6f})")
            frames.append(make_frame(image, i, matrix_to_quat(R), t, camera, keypoints, np.ones(8, bool), where))
        sequences.append(Sequence(id=scene_dir.name, camera=camera, frames=tuple(frames)))
    return Dataset(root=root, format="bop", split=split, keypoints=keypoints, sequences=tuple(sequences))
