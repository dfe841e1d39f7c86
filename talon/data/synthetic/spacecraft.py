"""The procedural spacecraft: a faceted mesh (MLI-wrapped bus, two solar wings, antenna boom, dish and feed),
its 3D keypoint model and its diameter.

Body frame (metres): origin at the bus centre, wings along +-y, antenna boom along +z. The geometry is fixed
(not seeded) so every generated dataset shares one keypoint model. The boom and the star tracker sit off-axis
so that no rotation maps the shape onto itself (a symmetric target has ambiguous poses).
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np
from scipy.spatial.distance import pdist

from talon.data.synthetic.materials import MATERIALS

BUS_SIZE = (1.0, 0.9, 1.1)
WING_ROOT, WING_SPAN, WING_WIDTH, WING_THICKNESS = 0.75, 1.8, 0.9, 0.03
BOOM_BASE, BOOM_LENGTH, BOOM_RADIUS = np.array([0.25, 0.2, BUS_SIZE[2] / 2]), 0.7, 0.035
DISH_RADIUS, DISH_DEPTH = 0.35, 0.08


@dataclass(frozen=True)
class Mesh:
    """Convex planar polygons. `faces (F, P)` index `vertices (V, 3)`, padded by repeating the last index;
    `normals (F, 3)` point outwards and `offsets (F,)` complete the planes `n . p = d`; `tangents (F, 2, 3)`
    and `origins (F, 3)` give each face's texture axes; `material (F,)` indexes `MATERIALS`; `two_sided (F,)`
    marks open shells (the dish) that are seen from both sides."""

    vertices: np.ndarray
    faces: np.ndarray
    normals: np.ndarray
    offsets: np.ndarray
    tangents: np.ndarray
    origins: np.ndarray
    material: np.ndarray
    two_sided: np.ndarray


@dataclass(frozen=True)
class Spacecraft:
    """The mesh, the keypoints `(K, 3)` in the body frame with their names, and the diameter (max vertex
    distance, metres)."""

    mesh: Mesh
    keypoints: np.ndarray
    names: tuple[str, ...]
    diameter: float


class _Builder:
    """Collects polygons; each polygon owns its vertices (the mesh is small, sharing buys nothing)."""

    def __init__(self) -> None:
        self.polys: list[np.ndarray] = []
        self.materials: list[int] = []
        self.two_sided: list[bool] = []

    def polygon(self, points: np.ndarray, material: str, outward_from: np.ndarray | None = None) -> None:
        """Add a convex planar polygon; with `outward_from` its winding is made to face away from that point,
        without it the polygon is two-sided."""
        points = np.asarray(points, np.float64)
        if outward_from is not None and np.dot(_newell(points), points.mean(0) - outward_from) < 0:
            points = points[::-1]
        self.polys.append(points)
        self.materials.append(MATERIALS.index(material))
        self.two_sided.append(outward_from is None)

    def box(self, center: np.ndarray, size: tuple[float, float, float], material: str,
            overrides: dict[str, str] | None = None) -> None:
        """Axis-aligned box; `overrides` maps a face name (`+x`, `-z`, ...) to another material."""
        center, half = np.asarray(center, np.float64), np.asarray(size, np.float64) / 2
        for axis, sign in itertools.product(range(3), (1, -1)):
            i, j = [a for a in range(3) if a != axis]
            corners = []
            for si, sj in ((-1, -1), (1, -1), (1, 1), (-1, 1)):
                p = center.copy()
                p[axis] += sign * half[axis]
                p[i] += si * half[i]
                p[j] += sj * half[j]
                corners.append(p)
            name = ("+" if sign > 0 else "-") + "xyz"[axis]
            self.polygon(np.array(corners), (overrides or {}).get(name, material), outward_from=center)

    def prism(self, p0: np.ndarray, p1: np.ndarray, radius: float, sides: int, material: str) -> None:
        """A closed `sides`-gon prism (a faceted cylinder) from `p0` to `p1`."""
        p0, p1 = np.asarray(p0, np.float64), np.asarray(p1, np.float64)
        axis = (p1 - p0) / np.linalg.norm(p1 - p0)
        e1 = np.cross(axis, [1.0, 0.0, 0.0] if abs(axis[0]) < 0.9 else [0.0, 1.0, 0.0])
        e1 /= np.linalg.norm(e1)
        e2 = np.cross(axis, e1)
        ang = np.linspace(0, 2 * np.pi, sides, endpoint=False)
        ring = radius * (np.cos(ang)[:, None] * e1 + np.sin(ang)[:, None] * e2)
        center = (p0 + p1) / 2
        for k in range(sides):
            a, b = ring[k], ring[(k + 1) % sides]
            self.polygon(np.array([p0 + a, p0 + b, p1 + b, p1 + a]), material, outward_from=center)
        self.polygon(p0 + ring, material, outward_from=center)
        self.polygon(p1 + ring, material, outward_from=center)

    def dish(self, vertex: np.ndarray, radius: float, depth: float, rings: int, segments: int, material: str) -> None:
        """A two-sided faceted paraboloid opening towards +z; ring quads are isosceles trapezoids (planar)."""
        r = np.linspace(0.0, radius, rings + 1)
        z = depth * (r / radius) ** 2
        ang = np.linspace(0, 2 * np.pi, segments, endpoint=False)
        for k in range(rings):
            for s in range(segments):
                a0, a1 = ang[s], ang[(s + 1) % segments]
                pts = [(r[k], a0, z[k]), (r[k + 1], a0, z[k + 1]), (r[k + 1], a1, z[k + 1]), (r[k], a1, z[k])]
                if k == 0:
                    pts = pts[:3]  # the innermost ring meets at the vertex: triangles
                self.polygon(np.array([vertex + [rr * np.cos(a), rr * np.sin(a), zz] for rr, a, zz in pts]),
                             material)

    def build(self) -> Mesh:
        size = max(len(p) for p in self.polys)
        vertices = np.concatenate(self.polys)
        starts = np.cumsum([0] + [len(p) for p in self.polys[:-1]])
        pairs = zip(starts, self.polys, strict=True)
        faces = np.array([[start + min(k, len(p) - 1) for k in range(size)] for start, p in pairs])
        normals = np.array([_newell(p) for p in self.polys])
        origins = np.array([p[0] for p in self.polys])
        tu = np.array([(p[1] - p[0]) / np.linalg.norm(p[1] - p[0]) for p in self.polys])
        tangents = np.stack([tu, np.cross(normals, tu)], axis=1)
        offsets = np.einsum("fi,fi->f", normals, np.array([p.mean(0) for p in self.polys]))
        return Mesh(vertices=vertices, faces=faces, normals=normals, offsets=offsets, tangents=tangents,
                    origins=origins, material=np.array(self.materials), two_sided=np.array(self.two_sided))


def _newell(points: np.ndarray) -> np.ndarray:
    """Unit normal of a planar polygon `(P, 3)` by Newell's method (right-handed with the winding)."""
    nxt = np.roll(points, -1, axis=0)
    n = np.sum(np.cross(points, nxt), axis=0)
    return n / np.linalg.norm(n)


def build_spacecraft() -> Spacecraft:
    """The default target: a ~1 m MLI bus, two 1.8 m wings, a 0.7 m boom with a 0.7 m dish; ~5.2 m across."""
    b = _Builder()
    bx, by, bz = BUS_SIZE
    b.box([0, 0, 0], BUS_SIZE, "mli_gold", {"-x": "mli_silver", "+z": "mli_silver"})
    b.box([bx / 2 + 0.06, -0.2, 0.3], (0.12, 0.15, 0.15), "black_anodised")  # star tracker
    wing_tips = []
    for sign in (1, -1):
        b.box([0, sign * (by / 2 + WING_ROOT) / 2, 0], (0.05, WING_ROOT - by / 2, 0.05), "white_paint")  # yoke
        y_mid = sign * (WING_ROOT + WING_SPAN / 2)
        b.box([0, y_mid, 0], (WING_WIDTH, WING_SPAN, WING_THICKNESS), "white_paint",
              {"+z": "solar_cell", "-z": "panel_back"})
        wing_tips += [[sx * WING_WIDTH / 2, sign * (WING_ROOT + WING_SPAN), WING_THICKNESS / 2] for sx in (1, -1)]
    boom_top = BOOM_BASE + [0, 0, BOOM_LENGTH]
    b.prism(BOOM_BASE, boom_top, BOOM_RADIUS, 8, "white_paint")
    b.dish(boom_top, DISH_RADIUS, DISH_DEPTH, 3, 16, "white_paint")
    feed_tip = boom_top + [0, 0, DISH_RADIUS**2 / (4 * DISH_DEPTH)]  # the paraboloid's focus
    b.prism(boom_top, feed_tip, 0.012, 6, "black_anodised")
    mesh = b.build()

    corners = [[sx * bx / 2, sy * by / 2, sz * bz / 2] for sx, sy, sz in itertools.product((1, -1), repeat=3)]
    names = [f"bus_{'+' if sx > 0 else '-'}x{'+' if sy > 0 else '-'}y{'+' if sz > 0 else '-'}z"
             for sx, sy, sz in itertools.product((1, -1), repeat=3)]
    names += [f"wing_{'+' if p[1] > 0 else '-'}y_tip_{'+' if p[0] > 0 else '-'}x" for p in wing_tips]
    keypoints = np.array(corners + wing_tips + [feed_tip.tolist()], np.float64)
    return Spacecraft(mesh=mesh, keypoints=keypoints, names=(*names, "antenna_tip"),
                      diameter=float(pdist(mesh.vertices).max()))
