"""Can a camera tell the target from its turns? The self-similarity margin of the embedded targets (issue 41).

The surface margin: the symmetric Chamfer distance (the mean of the two directed mean nearest-neighbour
distances) between area-weighted samples of the craft's surface and of its turned copy, each sample matched
only within its own material, minimised over turns of at least `MIN_TURN_DEG`, as a % of the diameter. The
search: `RANDOM_TURNS` random turns of at least that angle plus the quarter, half and three-quarter turns about
each body axis, each about the samples' area centroid; the best `REFINED` of them are then refined locally
(Nelder-Mead over the turn and a translation, so the minimum is over rigid motions, never below the bound).
The copy is an independent sampling of the same surface, so the sampling floor, the Chamfer distance between
the two samplings unturned, is printed beside it. The keypoint margin is the same for the keypoints as an
unlabelled point set (exact points: no floor). A best turn on the bound is a plain turn; one above it is the
nearest thing to a symmetry the craft has (its angle and axis are printed).

    python benchmarks/self_similarity.py                       # the default target beside the legacy one
    python benchmarks/self_similarity.py --mesh craft.ply [--scale 0.001] [--keypoints kp.json]
    python benchmarks/self_similarity.py --smoke-test          # fewer samples and turns
    ... --preview DIR                                          # also DIR/<target>.png: eight views, keypoints
"""

from __future__ import annotations

import argparse
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.optimize import minimize
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from talon.data.preview import target_sheet
from talon.data.synthetic.mesh import load_mesh_target
from talon.data.synthetic.spacecraft import DEFAULT_TARGET, Mesh, Spacecraft, build_spacecraft

MIN_TURN_DEG = 45.0
RANDOM_TURNS = 1500
REFINED = 6
SAMPLES = 6000
SEED = 0


@dataclass(frozen=True)
class Margin:
    """The least Chamfer distance over turns of at least the bound (metres), the turn `R (3, 3)` and translation
    `t (3,)` that give it, and the floor (metres, 0 for exact points)."""

    distance: float
    R: np.ndarray
    t: np.ndarray
    floor: float


def sample_surface(mesh: Mesh, n: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """`n` points `(n, 3)` uniform over the mesh's area and their material indices `(n,)`: each convex face is
    cut into a fan of triangles (padded corners give empty ones)."""
    corners = mesh.vertices[mesh.faces]  # (F, P, 3)
    a = np.repeat(corners[:, :1], corners.shape[1] - 2, axis=1).reshape(-1, 3)  # (F (P-2), 3)
    b, c = corners[:, 1:-1].reshape(-1, 3), corners[:, 2:].reshape(-1, 3)
    area = 0.5 * np.linalg.norm(np.cross(b - a, c - a), axis=1)
    pick = rng.choice(len(area), size=n, p=area / area.sum())
    r1, r2 = np.sqrt(rng.random(n))[:, None], rng.random(n)[:, None]  # uniform barycentrics
    points = (1 - r1) * a[pick] + r1 * (1 - r2) * b[pick] + r1 * r2 * c[pick]
    return points, np.repeat(mesh.material, corners.shape[1] - 2)[pick]


class Chamfer:
    """The symmetric, material-matched Chamfer distance between samples `a (N, 3)` and the rigid motion
    `p -> R p + t` of samples `b (M, 3)`, for many motions at once."""

    def __init__(self, a: np.ndarray, a_label: np.ndarray, b: np.ndarray, b_label: np.ndarray) -> None:
        labels = np.union1d(a_label, b_label)
        self.a = [a[a_label == m] for m in labels]
        self.b = [b[b_label == m] for m in labels]
        self.trees_a, self.trees_b = [cKDTree(p) for p in self.a], [cKDTree(p) for p in self.b]
        self.n_a, self.n_b = len(a), len(b)

    def __call__(self, R: np.ndarray, t: np.ndarray) -> np.ndarray:
        """`R (T, 3, 3)`, `t (T, 3)` -> `(T,)` metres."""
        ab, ba = np.zeros(len(R)), np.zeros(len(R))
        for a, b, tree_a, tree_b in zip(self.a, self.b, self.trees_a, self.trees_b, strict=True):
            moved = np.einsum("tij,nj->tni", R, b) + t[:, None]  # (T, M_m, 3): the copy's samples, turned
            ba += tree_a.query(moved.reshape(-1, 3))[0].reshape(len(R), -1).sum(1)
            back = np.einsum("tji,tnj->tni", R, a[None] - t[:, None])  # (T, N_m, 3): R^T (a - t)
            ab += tree_b.query(back.reshape(-1, 3))[0].reshape(len(R), -1).sum(1)
        return (ab / self.n_a + ba / self.n_b) / 2


def candidate_turns(count: int, rng: np.random.Generator) -> np.ndarray:
    """`count` uniformly random turns of at least the bound, then the quarter, half and three-quarter turns
    about each body axis: `(count + 9, 3, 3)`."""
    turns = []
    while sum(len(t) for t in turns) < count:
        r = Rotation.random(2 * count, random_state=rng)
        turns.append(r[r.magnitude() >= np.radians(MIN_TURN_DEG)].as_matrix())
    axes = Rotation.from_rotvec([axis * np.radians(deg) for axis in np.eye(3) for deg in (90, 180, 270)])
    return np.concatenate([np.concatenate(turns)[:count], axes.as_matrix()])


def _bounded(rotvec: np.ndarray) -> Rotation:
    """The rotation of `rotvec`, lengthened to the bound when shorter: the search never leaves the set."""
    turn, floor = Rotation.from_rotvec(rotvec), np.radians(MIN_TURN_DEG)
    if turn.magnitude() >= floor:
        return turn
    short = turn.as_rotvec()  # the same turn, its angle in [0, pi]
    norm = np.linalg.norm(short)
    return Rotation.from_rotvec(short / norm * floor if norm > 0 else np.array([floor, 0.0, 0.0]))


def margin(chamfer: Chamfer, centre: np.ndarray, scale: float, turns: np.ndarray, floor: float,
           batch: int = 32) -> Margin:
    """The least Chamfer distance over `turns (T, 3, 3)` about `centre (3,)`, refined locally from the best
    `REFINED`; `scale` (metres) sizes the translation steps."""
    t0 = centre[None] - turns @ centre  # (T, 3): turns about the centre
    scores = np.concatenate([chamfer(turns[i:i + batch], t0[i:i + batch]) for i in range(0, len(turns), batch)])
    best = Margin(distance=np.inf, R=np.eye(3), t=np.zeros(3), floor=floor)
    for i in np.argsort(scores)[:REFINED]:
        x0 = np.concatenate([Rotation.from_matrix(turns[i]).as_rotvec(), t0[i] / scale])

        def cost(x: np.ndarray) -> float:
            return float(chamfer(_bounded(x[:3]).as_matrix()[None], x[None, 3:] * scale)[0])

        simplex = np.vstack([x0, x0 + np.diag([0.05] * 3 + [0.02] * 3)])
        res = minimize(cost, x0, method="Nelder-Mead",
                       options={"initial_simplex": simplex, "xatol": 1e-3, "fatol": 1e-6 * scale, "maxfev": 400})
        if res.fun < best.distance:
            best = Margin(distance=float(res.fun), R=_bounded(res.x[:3]).as_matrix(), t=res.x[3:] * scale,
                          floor=floor)
    return best


def surface_margin(craft: Spacecraft, samples: int, turns: np.ndarray, rng: np.random.Generator) -> Margin:
    a, a_label = sample_surface(craft.mesh, samples, rng)
    b, b_label = sample_surface(craft.mesh, samples, rng)
    chamfer = Chamfer(a, a_label, b, b_label)
    floor = float(chamfer(np.eye(3)[None], np.zeros((1, 3)))[0])
    return margin(chamfer, a.mean(0), craft.diameter, turns, floor)


def keypoint_margin(craft: Spacecraft, turns: np.ndarray) -> Margin:
    k = craft.keypoints
    label = np.zeros(len(k), int)
    return margin(Chamfer(k, label, k, label), k.mean(0), craft.diameter, turns, 0.0)


def describe(m: Margin, diameter: float) -> str:
    """`4.61 % (floor 0.47 %), best turn 45.0 deg about (+0.12, -0.98, +0.15), on the bound`."""
    rotvec = Rotation.from_matrix(m.R).as_rotvec()
    angle = np.degrees(np.linalg.norm(rotvec))
    axis = ", ".join(f"{v:+.2f}" for v in rotvec / np.linalg.norm(rotvec))
    where = "on the bound (a plain turn)" if angle < MIN_TURN_DEG + 0.5 else "above the bound"
    return (f"{100 * m.distance / diameter:5.2f} % (floor {100 * m.floor / diameter:.2f} %), best turn "
            f"{angle:5.1f} deg about ({axis}), {where}, shift {np.linalg.norm(m.t) / diameter * 100:.1f} % of D")


def report(name: str, craft: Spacecraft, samples: int, turns: np.ndarray, preview: Path | None) -> None:
    if preview is not None:
        print(f"{name}: preview {target_sheet(craft, preview / f'{name}.png')}")
    start = time.perf_counter()
    surface = surface_margin(craft, samples, turns, np.random.default_rng(SEED))
    points = keypoint_margin(craft, turns)
    print(f"{name}: diameter {craft.diameter:.3f} m, {len(craft.mesh.faces)} faces, {samples} samples per surface, "
          f"{len(craft.keypoints)} keypoints ({time.perf_counter() - start:.0f} s)")
    print(f"  surface margin  {describe(surface, craft.diameter)}")
    print(f"  keypoint margin {describe(points, craft.diameter)}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--mesh", type=Path, help="a mesh file instead of the embedded targets")
    parser.add_argument("--scale", type=float, default=1.0, help="metres per mesh unit")
    parser.add_argument("--keypoints", type=Path, help="named 3D keypoints (JSON) of the mesh")
    parser.add_argument("--num-keypoints", type=int, default=11, help="keypoints sampled without --keypoints")
    parser.add_argument("--preview", type=Path, help="folder to write each target's eight views to")
    parser.add_argument("--smoke-test", action="store_true", help="600 samples and 60 random turns")
    args = parser.parse_args()
    samples, count = (600, 60) if args.smoke_test else (SAMPLES, RANDOM_TURNS)
    turns = candidate_turns(count, np.random.default_rng(SEED))
    print(f"self-similarity over {len(turns)} turns of at least {MIN_TURN_DEG:.0f} deg, best {REFINED} refined; "
          "% of the diameter")
    if args.mesh:
        report(args.mesh.stem, load_mesh_target(args.mesh, args.scale, args.keypoints, args.num_keypoints),
               samples, turns, args.preview)
        return
    for name in (DEFAULT_TARGET, "legacy"):
        report(name, build_spacecraft(name), samples, turns, args.preview)


if __name__ == "__main__":
    main()
