"""A target the user brings (`talon synth --mesh`): a mesh file read with trimesh, as a `Spacecraft`.

- Formats: PLY, OBJ (with its MTL), GLB / glTF and STL, told by the file's suffix. Every part of the file's
  scene, placed by the scene's transforms, makes one mesh; polygons arrive as triangles, and triangles of no
  area are dropped.
- Units and frame: `scale` metres per mesh unit (0.001 for millimetres, as SwissCube's and SPEED's meshes are),
  applied to the mesh and the keypoint file alike. The body frame is the mesh's own; the camera tracks its
  origin, which must lie within the mesh's bounds.
- Sides: a watertight mesh with consistent winding is one-sided (wound outwards, back faces culled); any other
  is two-sided, since its normals cannot be trusted.
- Materials: a part whose material is named after a renderer material (`solar_cell`, ...) gets it; otherwise
  each face's colour (face colours, vertex colours averaged over the face, or the part's material colour) goes
  to the renderer material whose diffuse albedo is nearest in CIELAB; `DEFAULT_MATERIAL` where there is none.
- Keypoints: a JSON file of named 3D points, either a dataset's `keypoints.json` (`keypoints_3d`, optional
  `names`) or `{"name": [x, y, z], ...}`; without one, `num_keypoints` vertices by farthest-point sampling
  (the first the vertex farthest from the vertices' centroid), named `kp_00`, `kp_01`, ...

Every problem is an `InputError` naming the file: unknown format, unreadable file, empty mesh, no faces,
non-finite vertices, keypoints farther outside the mesh's bounds than its diameter.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import TYPE_CHECKING

import cv2
import numpy as np
from scipy.spatial import ConvexHull
from scipy.spatial.distance import pdist

from talon.cli.errors import InputError
from talon.data.synthetic.materials import DIFFUSE, MATERIALS
from talon.data.synthetic.spacecraft import Mesh, Spacecraft

if TYPE_CHECKING:
    import trimesh

SUFFIXES = (".ply", ".obj", ".glb", ".gltf", ".stl")
DEFAULT_MATERIAL = "white_paint"
DIAMETER_BY_HULL = 4096  # above this many vertices the diameter is taken over the convex hull's vertices


def load_mesh_target(path: str | Path, scale: float = 1.0, keypoints: str | Path | None = None,
                     num_keypoints: int = 11) -> Spacecraft:
    """The spacecraft of mesh file `path` (module docstring); `keypoints`: a JSON keypoint file, else
    `num_keypoints` sampled on the vertices."""
    import trimesh  # here, not at the top: its import takes seconds, and only a mesh target needs it

    path = Path(path)
    vertices, faces, colours, named = _read_parts(path)
    vertices = vertices * scale
    if not np.isfinite(vertices).all():
        bad = int((~np.isfinite(vertices).all(axis=1)).sum())
        raise InputError(f"{path}: {bad} of its {len(vertices)} vertices are not finite")
    a, b, c = (vertices[faces[:, k]] for k in range(3))
    cross = np.cross(b - a, c - a)  # (F, 3): twice the area along the normal
    area = np.linalg.norm(cross, axis=1)
    keep = area > 1e-12 * max(float(np.ptp(vertices, axis=0).max()), 1e-300) ** 2
    if not keep.any():
        raise InputError(f"{path}: none of its {len(faces)} faces has an area")
    merged = trimesh.Trimesh(vertices, faces[keep], process=True)  # shares vertices between faces, keeps faces
    material = _materials(colours[keep], named[keep])
    one_sided = bool(merged.is_watertight and merged.is_winding_consistent)
    faces = merged.faces[:, ::-1] if one_sided and merged.volume < 0 else merged.faces  # wound outwards
    mesh = _mesh(np.asarray(merged.vertices, np.float64), np.asarray(faces), material, two_sided=not one_sided)
    lo, hi = mesh.vertices.min(axis=0), mesh.vertices.max(axis=0)
    diameter = _diameter(mesh.vertices)
    if np.linalg.norm(np.clip(0.0, lo, hi)) > 0.05 * diameter:
        raise InputError(f"{path}: its origin lies outside its bounds {lo.round(4).tolist()} to "
                         f"{hi.round(4).tolist()} m; the camera tracks the origin, so centre the mesh on it")
    if keypoints is None:
        points, names = _sampled_keypoints(path, mesh.vertices, num_keypoints)
    else:
        points, names = _keypoint_file(Path(keypoints))
        points = points * scale
        outside = np.linalg.norm(np.maximum(lo - points, 0.0) + np.maximum(points - hi, 0.0), axis=1)
        if outside.max() > diameter:
            k = int(outside.argmax())
            raise InputError(f"{keypoints}: keypoint {names[k]!r} at {points[k].round(4).tolist()} m lies "
                             f"{outside[k]:.4g} m outside the bounds of {path}, more than its diameter "
                             f"{diameter:.4g} m (are both in the same units? scale {scale} applies to both)")
    return Spacecraft(mesh=mesh, keypoints=points, names=names, diameter=diameter)


def _read_parts(path: Path) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Every triangle part of the file, concatenated: vertices `(V, 3)`, faces `(F, 3)`, face colours `(F, 3)`
    sRGB in [0, 1] (NaN where none) and the renderer material a part's material names `(F,)` (-1 where none)."""
    if path.suffix.lower() not in SUFFIXES:
        raise InputError(f"{path}: unknown mesh format {path.suffix or '(no suffix)'!r}; "
                         f"one of {', '.join(SUFFIXES)}")
    if not path.is_file():
        raise InputError(f"{path}: no such mesh file")
    import trimesh

    try:
        # process=False: the vertices as written, so that non-finite ones are seen rather than dropped.
        parts = trimesh.load_scene(path, file_type=path.suffix.lower()[1:], process=False).dump()
    except Exception as err:  # trimesh raises anything from a bad file: say which file and what
        raise InputError(f"{path}: not a readable {path.suffix.lower()[1:].upper()} mesh ({err})") from err
    meshes = [p for p in parts if isinstance(p, trimesh.Trimesh)]
    if not any(len(m.vertices) for m in parts if hasattr(m, "vertices")):
        raise InputError(f"{path}: the mesh is empty (no vertices)")
    if not any(len(m.faces) for m in meshes):
        raise InputError(f"{path}: the mesh has no faces (a point cloud?)")
    offsets = np.cumsum([0] + [len(m.vertices) for m in meshes[:-1]])
    vertices = np.concatenate([np.asarray(m.vertices, np.float64) for m in meshes])
    faces = np.concatenate([np.asarray(m.faces) + o for m, o in zip(meshes, offsets, strict=True)])
    colours = np.concatenate([_face_colours(m) for m in meshes])
    named = np.concatenate([np.full(len(m.faces), _named_material(m)) for m in meshes])
    return vertices, faces, colours, named


def _face_colours(mesh: trimesh.Trimesh) -> np.ndarray:
    """`(F, 3)` sRGB in [0, 1] per face: face or vertex colours, else the material's colour, else NaN."""
    visual = mesh.visual
    if visual.kind in ("face", "vertex"):
        return np.asarray(visual.face_colors[:, :3], np.float64) / 255.0
    if visual.kind == "texture" and getattr(visual, "material", None) is not None:
        return np.tile(np.asarray(visual.material.main_color[:3], np.float64) / 255.0, (len(mesh.faces), 1))
    return np.full((len(mesh.faces), 3), np.nan)


def _named_material(mesh: trimesh.Trimesh) -> int:
    """The renderer material a part's material is named after, -1 when it is not."""
    name = getattr(getattr(mesh.visual, "material", None), "name", None)
    return MATERIALS.index(name) if name in MATERIALS else -1


def _lab(srgb: np.ndarray) -> np.ndarray:
    """sRGB colours `(N, 3)` in [0, 1] -> CIELAB `(N, 3)`."""
    return cv2.cvtColor(srgb.astype(np.float32)[None], cv2.COLOR_RGB2Lab)[0].astype(np.float64)


def _materials(colours: np.ndarray, named: np.ndarray) -> np.ndarray:
    """Material indices `(F,)`: the named one, else the nearest diffuse albedo in CIELAB, else the default."""
    linear = DIFFUSE[:, ::-1].astype(np.float64)  # (M, 3) RGB linear reflectances
    srgb = np.where(linear <= 0.0031308, 12.92 * linear, 1.055 * linear ** (1 / 2.4) - 0.055)
    coloured = np.isfinite(colours).all(axis=1)
    out = np.full(len(colours), MATERIALS.index(DEFAULT_MATERIAL))
    if coloured.any():
        dist = np.linalg.norm(_lab(colours[coloured])[:, None] - _lab(srgb)[None], axis=-1)  # (F', M)
        out[coloured] = dist.argmin(axis=1)
    return np.where(named >= 0, named, out)


def _mesh(vertices: np.ndarray, faces: np.ndarray, material: np.ndarray, two_sided: bool) -> Mesh:
    """The renderer's mesh of triangles `faces (F, 3)` over `vertices (V, 3)`: planes, texture axes from each
    triangle's first edge."""
    a, b, c = (vertices[faces[:, k]] for k in range(3))
    normals = np.cross(b - a, c - a)
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    tu = (b - a) / np.linalg.norm(b - a, axis=1, keepdims=True)
    return Mesh(vertices=vertices, faces=faces, normals=normals, offsets=np.einsum("fi,fi->f", normals, a),
                tangents=np.stack([tu, np.cross(normals, tu)], axis=1), origins=a, material=material,
                two_sided=np.full(len(faces), two_sided))


def _diameter(vertices: np.ndarray) -> float:
    """The largest distance between two vertices (over the convex hull's vertices for large meshes)."""
    if len(vertices) > DIAMETER_BY_HULL:
        vertices = vertices[ConvexHull(vertices, qhull_options="QJ").vertices]  # QJ: flat meshes too
    return float(pdist(vertices).max())


def farthest_points(points: np.ndarray, k: int) -> np.ndarray:
    """Indices `(k,)` into `points (N, 3)` by farthest-point sampling: the point farthest from the centroid,
    then each time the point farthest from those chosen."""
    chosen = [int(np.linalg.norm(points - points.mean(axis=0), axis=1).argmax())]
    nearest = np.linalg.norm(points - points[chosen[0]], axis=1)  # (N,): distance to the nearest chosen point
    for _ in range(k - 1):
        chosen.append(int(nearest.argmax()))
        nearest = np.minimum(nearest, np.linalg.norm(points - points[chosen[-1]], axis=1))
    return np.array(chosen)


def _sampled_keypoints(path: Path, vertices: np.ndarray, k: int) -> tuple[np.ndarray, tuple[str, ...]]:
    unique = np.unique(vertices, axis=0)
    if k > len(unique):
        raise InputError(f"{path}: {k} keypoints asked for, but the mesh has only {len(unique)} distinct vertices")
    return unique[farthest_points(unique, k)], tuple(f"kp_{i:02d}" for i in range(k))


def _keypoint_file(path: Path) -> tuple[np.ndarray, tuple[str, ...]]:
    """Points `(K, 3)` in mesh units and their names from a keypoint JSON file (module docstring)."""
    if not path.is_file():
        raise InputError(f"{path}: no such keypoint file")
    try:
        data = json.loads(path.read_text())
        if isinstance(data, dict) and "keypoints_3d" in data:
            points = np.asarray(data["keypoints_3d"], np.float64)
            names = tuple(str(n) for n in data.get("names") or (f"kp_{i:02d}" for i in range(len(points))))
        elif isinstance(data, dict):
            names, points = tuple(data), np.asarray(list(data.values()), np.float64)
        else:
            raise ValueError("expected an object")
    except (ValueError, TypeError) as err:
        raise InputError(f"{path}: not a keypoint file ({err}); expected {{\"keypoints_3d\": [[x, y, z], ...], "
                         "\"names\": [...]}} or {\"name\": [x, y, z], ...}") from err
    if points.ndim != 2 or points.shape[1] != 3 or len(points) < 4:
        raise InputError(f"{path}: keypoints must be at least 4 points of 3 numbers, got shape {points.shape}")
    if len(names) != len(points) or len(set(names)) != len(names):
        raise InputError(f"{path}: {len(points)} keypoints need as many distinct names, got {len(names)}")
    if not np.isfinite(points).all():
        raise InputError(f"{path}: keypoints must be finite")
    return points, names
