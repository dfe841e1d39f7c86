"""The turn that maps a point set nearest onto itself: how far a target is from having a symmetry.

The margin of two point sets is their symmetric Chamfer distance (the mean of the two directed mean
nearest-neighbour distances, each point matched only within its own label), minimised over the rigid motions
whose rotation turns by at least `MIN_TURN_DEG`. The search: `RANDOM_TURNS` uniformly random turns of at least
that angle plus the quarter, half and three-quarter turns about each body axis, each about the sets' centroid;
the best `REFINED` of them are refined locally (Nelder-Mead over the turn and a translation, never below the
bound). A best turn on the bound is a plain turn; one above it is the nearest thing to a symmetry the set has.

`benchmarks/self_similarity.py` measures a target's surface and keypoint margins with it (the target issue's
criterion); `talon evaluate` reads how many frames a model put nearer the keypoints' best turn than the truth.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import minimize
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

MIN_TURN_DEG = 45.0
RANDOM_TURNS = 1500
REFINED = 6
SEED = 0


@dataclass(frozen=True)
class Margin:
    """The least Chamfer distance over turns of at least the bound (metres), the turn `R (3, 3)` and translation
    `t (3,)` that give it (`p -> R p + t`), and the floor (metres, 0 for exact points)."""

    distance: float
    R: np.ndarray
    t: np.ndarray
    floor: float

    @property
    def angle_deg(self) -> float:
        return float(np.degrees(Rotation.from_matrix(self.R).magnitude()))

    @property
    def axis(self) -> np.ndarray:
        """The turn's unit axis `(3,)` (body frame)."""
        rotvec = Rotation.from_matrix(self.R).as_rotvec()
        return rotvec / max(float(np.linalg.norm(rotvec)), 1e-12)


class Chamfer:
    """The symmetric, label-matched Chamfer distance between points `a (N, 3)` and the rigid motion
    `p -> R p + t` of points `b (M, 3)`, for many motions at once."""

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
            moved = np.einsum("tij,nj->tni", R, b) + t[:, None]  # (T, M_m, 3): the copy's points, turned
            ba += tree_a.query(moved.reshape(-1, 3))[0].reshape(len(R), -1).sum(1)
            back = np.einsum("tji,tnj->tni", R, a[None] - t[:, None])  # (T, N_m, 3): R^T (a - t)
            ab += tree_b.query(back.reshape(-1, 3))[0].reshape(len(R), -1).sum(1)
        return (ab / self.n_a + ba / self.n_b) / 2


def candidate_turns(count: int = RANDOM_TURNS, seed: int = SEED) -> np.ndarray:
    """`count` uniformly random turns of at least the bound, then the quarter, half and three-quarter turns
    about each body axis: `(count + 9, 3, 3)`."""
    rng = np.random.default_rng(seed)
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


def keypoint_margin(points: np.ndarray, scale: float, turns: np.ndarray | None = None) -> Margin:
    """The margin of keypoints `points (K, 3)` (body frame, metres) as an unlabelled set against themselves;
    `scale` is the target's size (its diameter) and `turns` the candidates (default `candidate_turns()`)."""
    points = np.asarray(points, np.float64)
    label = np.zeros(len(points), int)
    turns = candidate_turns() if turns is None else turns
    return margin(Chamfer(points, label, points, label), points.mean(0), scale, turns, 0.0)
