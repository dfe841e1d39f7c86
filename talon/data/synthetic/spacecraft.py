"""The embedded spacecraft: faceted meshes of convex polygons, their 3D keypoint models and diameters, the
kit that builds them, and the two built-in targets, chosen by name (`build_spacecraft`, `TARGETS`).

Body frame (metres): origin at the bus centre. The geometry is fixed (not seeded) so every dataset of a target
shares one keypoint model. `tango_like`, the default, is modelled on a small formation-flying spacecraft (a
PRISMA/Tango-like box bus with body-mounted cells on +z, one solar wing on +y canted 20 deg up, an off-axis
dish on a mast at -y and three antennas of different lengths under -z); opposite bus faces carry different
materials, and its bus spans 44 % of the diameter. Its self-similarity margin over turns of at least 45 deg
is printed by `benchmarks/self_similarity.py`. `legacy` is the first target (a 1 m bus with two equal wings
on +-y and a boom along +z), kept so that earlier results reproduce: a half turn about z maps its bus and
wings onto themselves.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np
from scipy.spatial.distance import pdist
from scipy.spatial.transform import Rotation

from talon.cli.errors import InputError
from talon.data.synthetic.materials import MATERIALS

# legacy
BUS_SIZE = (1.0, 0.9, 1.1)
WING_ROOT, WING_SPAN, WING_WIDTH, WING_THICKNESS = 0.75, 1.8, 0.9, 0.03
BOOM_BASE, BOOM_LENGTH, BOOM_RADIUS = np.array([0.25, 0.2, BUS_SIZE[2] / 2]), 0.7, 0.035
DISH_RADIUS, DISH_DEPTH = 0.35, 0.08
# tango_like
TANGO_BUS = (1.4, 1.0, 0.9)
TANGO_WING_HINGE = np.array([-0.15, TANGO_BUS[1] / 2 + 0.12, 0.25])  # where the yoke meets the wing's root
TANGO_WING, TANGO_WING_CANT = (0.9, 1.3, 0.03), 20.0  # width (x), span, thickness; degrees up about x
TANGO_MAST = np.array([0.3, -TANGO_BUS[1] / 2, -0.1]), 0.25, 0.3  # base on -y, out along -y, up along +z
TANGO_DISH_RADIUS, TANGO_DISH_DEPTH = 0.4, 0.09
TANGO_ANTENNAS = {"antenna_long": ((0.55, 0.35), 0.6), "antenna_mid": ((-0.5, -0.35), 0.4),
                  "antenna_short": ((0.5, -0.35), 0.22)}  # (x, y) on the -z face, length down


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

    @property
    def coord_frame(self) -> tuple[np.ndarray, float]:
        """The frame of the craft's object coordinates (`talon.data.dense`, `coords`): the centre `(3,)` of its
        vertices' axis-aligned bounding box and half that box's diagonal (metres), so that every surface point
        `p` has `|(p - centre) / scale|_i <= 1`."""
        lo, hi = self.mesh.vertices.min(0), self.mesh.vertices.max(0)
        return (lo + hi) / 2, float(np.linalg.norm(hi - lo) / 2)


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
            overrides: dict[str, str] | None = None, axes: np.ndarray | None = None) -> None:
        """A box, axis-aligned or with its own axes `axes (3, 3)` (rows: its x, y, z in the body frame, an
        orthonormal frame); `overrides` maps a face name (`+x`, `-z`, ... along its own axes) to another
        material."""
        center, half = np.asarray(center, np.float64), np.asarray(size, np.float64) / 2
        axes = np.eye(3) if axes is None else np.asarray(axes, np.float64)
        for axis, sign in itertools.product(range(3), (1, -1)):
            i, j = [a for a in range(3) if a != axis]
            corners = [center + sign * half[axis] * axes[axis] + si * half[i] * axes[i] + sj * half[j] * axes[j]
                       for si, sj in ((-1, -1), (1, -1), (1, 1), (-1, 1))]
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


def _bus_corners(size: tuple[float, float, float]) -> tuple[list[list[float]], list[str]]:
    """The 8 corners of a bus box of `size` centred at the origin and their names (`bus_+x+y+z`, ...)."""
    signs = list(itertools.product((1, -1), repeat=3))
    corners = [[sx * size[0] / 2, sy * size[1] / 2, sz * size[2] / 2] for sx, sy, sz in signs]
    names = ["bus_" + "".join(f"{'+' if v > 0 else '-'}{a}" for v, a in zip(sign, "xyz", strict=True))
             for sign in signs]
    return corners, names


def _dish_with_feed(b: _Builder, vertex: np.ndarray, radius: float, depth: float) -> np.ndarray:
    """A white dish opening towards +z from `vertex` and its thin feed up to the focus; returns the feed tip."""
    b.dish(vertex, radius, depth, 3, 16, "white_paint")
    feed_tip = vertex + [0.0, 0.0, radius**2 / (4 * depth)]  # the paraboloid's focus
    b.prism(vertex, feed_tip, 0.012, 6, "black_anodised")
    return feed_tip


def _finish(b: _Builder, points: list, names: list[str]) -> Spacecraft:
    """The built mesh with its keypoints `points (K, 3)`, their names, and its diameter."""
    mesh = b.build()
    return Spacecraft(mesh=mesh, keypoints=np.array(points, np.float64), names=tuple(names),
                      diameter=float(pdist(mesh.vertices).max()))


def tango_like() -> Spacecraft:
    """The default target, ~3.2 m across: a 1.4 x 1.0 x 0.9 m bus (+x gold and -x silver MLI, +y white
    radiator, -y silver, +z body-mounted cells, -z grey), a 0.9 x 1.3 m wing on a short yoke off +y, hinged
    high and towards -x and canted 20 deg up (cells up), a 0.8 m dish on an L-shaped mast off -y, antennas of
    0.6, 0.4 and 0.22 m under -z and a star tracker on -x. 14 keypoints: the bus's 8 corners, the wing's two
    outer corners, the feed tip and the three antenna tips."""
    b = _Builder()
    bx, by, bz = TANGO_BUS
    b.box([0, 0, 0], TANGO_BUS, "mli_gold", {"-x": "mli_silver", "+y": "white_paint", "-y": "mli_silver",
                                             "+z": "solar_cell", "-z": "panel_back"})
    b.box([-bx / 2 - 0.08, 0.2, 0.2], (0.16, 0.2, 0.2), "black_anodised")  # star tracker
    points, names = _bus_corners(TANGO_BUS)
    hinge = TANGO_WING_HINGE
    yoke = hinge[1] - by / 2
    b.box([hinge[0], by / 2 + yoke / 2, hinge[2]], (0.06, yoke, 0.06), "white_paint")
    width, span, thickness = TANGO_WING
    axes = Rotation.from_euler("x", TANGO_WING_CANT, degrees=True).as_matrix().T  # rows: the wing's x, y, z
    b.box(hinge + axes[1] * span / 2, TANGO_WING, "white_paint", {"+z": "solar_cell", "-z": "panel_back"}, axes)
    tip = hinge + axes[1] * span + axes[2] * thickness / 2  # the middle of the wing's outer edge, cell side
    points += [(tip + axes[0] * width / 2).tolist(), (tip - axes[0] * width / 2).tolist()]
    names += ["wing_tip_+x", "wing_tip_-x"]
    base, out, up = TANGO_MAST
    elbow = base + [0.0, -out, 0.0]
    b.prism(base, elbow, 0.03, 8, "white_paint")
    b.prism(elbow, elbow + [0.0, 0.0, up], 0.03, 8, "white_paint")
    points.append(_dish_with_feed(b, elbow + [0.0, 0.0, up], TANGO_DISH_RADIUS, TANGO_DISH_DEPTH).tolist())
    names.append("feed_tip")
    for name, ((x, y), length) in TANGO_ANTENNAS.items():
        root = np.array([x, y, -bz / 2])
        b.prism(root, root - [0.0, 0.0, length], 0.012, 6, "black_anodised")
        points.append((root - [0.0, 0.0, length]).tolist())
        names.append(name)
    return _finish(b, points, names)


def legacy() -> Spacecraft:
    """The first target: a ~1 m MLI bus, two 1.8 m wings, a 0.7 m boom with a 0.7 m dish; ~5.2 m across."""
    b = _Builder()
    by = BUS_SIZE[1]
    b.box([0, 0, 0], BUS_SIZE, "mli_gold", {"-x": "mli_silver", "+z": "mli_silver"})
    b.box([BUS_SIZE[0] / 2 + 0.06, -0.2, 0.3], (0.12, 0.15, 0.15), "black_anodised")  # star tracker
    wing_tips = []
    for sign in (1, -1):
        b.box([0, sign * (by / 2 + WING_ROOT) / 2, 0], (0.05, WING_ROOT - by / 2, 0.05), "white_paint")  # yoke
        y_mid = sign * (WING_ROOT + WING_SPAN / 2)
        b.box([0, y_mid, 0], (WING_WIDTH, WING_SPAN, WING_THICKNESS), "white_paint",
              {"+z": "solar_cell", "-z": "panel_back"})
        wing_tips += [[sx * WING_WIDTH / 2, sign * (WING_ROOT + WING_SPAN), WING_THICKNESS / 2] for sx in (1, -1)]
    boom_top = BOOM_BASE + [0, 0, BOOM_LENGTH]
    b.prism(BOOM_BASE, boom_top, BOOM_RADIUS, 8, "white_paint")
    feed_tip = _dish_with_feed(b, boom_top, DISH_RADIUS, DISH_DEPTH)
    corners, names = _bus_corners(BUS_SIZE)
    names += [f"wing_{'+' if p[1] > 0 else '-'}y_tip_{'+' if p[0] > 0 else '-'}x" for p in wing_tips]
    return _finish(b, corners + wing_tips + [feed_tip.tolist()], [*names, "antenna_tip"])


TARGETS = {"tango_like": tango_like, "legacy": legacy}
DEFAULT_TARGET = "tango_like"


def build_spacecraft(target: str = DEFAULT_TARGET) -> Spacecraft:
    """The embedded target of that name (`TARGETS`): the default, or `legacy`, the first one."""
    if target not in TARGETS:
        raise InputError(f"target {target!r}: not one of {', '.join(TARGETS)}")
    return TARGETS[target]()
