"""Can a camera tell the target from its turns? The self-similarity margin of the embedded targets (issue 41).

The surface margin: the margin (`talon.geometry.turns`: the symmetric Chamfer distance minimised over rigid
motions that turn by at least `MIN_TURN_DEG`) between area-weighted samples of the craft's surface and of its
turned copy, each sample matched only within its own material, as a % of the diameter. The copy is an
independent sampling of the same surface, so the sampling floor, the Chamfer distance between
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
from pathlib import Path

import numpy as np

from talon.data.preview import target_sheet
from talon.data.synthetic.mesh import load_mesh_target
from talon.data.synthetic.spacecraft import DEFAULT_TARGET, Mesh, Spacecraft, build_spacecraft
from talon.geometry.turns import (
    MIN_TURN_DEG,
    RANDOM_TURNS,
    REFINED,
    SEED,
    Chamfer,
    Margin,
    candidate_turns,
    keypoint_margin,
    margin,
)

SAMPLES = 6000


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


def surface_margin(craft: Spacecraft, samples: int, turns: np.ndarray, rng: np.random.Generator) -> Margin:
    a, a_label = sample_surface(craft.mesh, samples, rng)
    b, b_label = sample_surface(craft.mesh, samples, rng)
    chamfer = Chamfer(a, a_label, b, b_label)
    floor = float(chamfer(np.eye(3)[None], np.zeros((1, 3)))[0])
    return margin(chamfer, a.mean(0), craft.diameter, turns, floor)


def describe(m: Margin, diameter: float) -> str:
    """`4.61 % (floor 0.47 %), best turn 45.0 deg about (+0.12, -0.98, +0.15), on the bound`."""
    angle = m.angle_deg
    axis = ", ".join(f"{v:+.2f}" for v in m.axis)
    where = "on the bound (a plain turn)" if angle < MIN_TURN_DEG + 0.5 else "above the bound"
    return (f"{100 * m.distance / diameter:5.2f} % (floor {100 * m.floor / diameter:.2f} %), best turn "
            f"{angle:5.1f} deg about ({axis}), {where}, shift {np.linalg.norm(m.t) / diameter * 100:.1f} % of D")


def report(name: str, craft: Spacecraft, samples: int, turns: np.ndarray, preview: Path | None) -> None:
    if preview is not None:
        print(f"{name}: preview {target_sheet(craft, preview / f'{name}.png')}")
    start = time.perf_counter()
    surface = surface_margin(craft, samples, turns, np.random.default_rng(SEED))
    points = keypoint_margin(craft.keypoints, craft.diameter, turns)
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
    turns = candidate_turns(count, SEED)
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
