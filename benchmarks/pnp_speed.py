"""Microseconds per PnP solve (OpenCV SQPnP / EPnP, with and without LM refinement) on synthetic
correspondences with 1 px noise, and the median pose error they reach. Prints a table."""

from __future__ import annotations

import argparse
import time

import numpy as np

from talon.geometry.camera import SPADES_K, Camera, project
from talon.geometry.pnp import solve_pnp
from talon.geometry.rotations import matrix_to_quat, quat_angle, random_rotations

MODEL = np.array([[x, y, z] for x in (-0.5, 0.5) for y in (-0.4, 0.4) for z in (-0.3, 0.3)]
                 + [[1.6, 0, 0], [-1.6, 0, 0], [0, 0, 0.9]])


def run(n: int, noise_px: float) -> list[tuple[str, float, float, float]]:
    rng = np.random.default_rng(0)
    cam = Camera(K=SPADES_K, width=1280, height=720)
    R = random_rotations(n, rng)
    t = np.c_[rng.uniform(-0.5, 0.5, n), rng.uniform(-0.3, 0.3, n), rng.uniform(3, 30, n)]
    uv = project(MODEL, R, t, cam) + rng.normal(0, noise_px, (n, len(MODEL), 2))
    rows = []
    for name, kwargs in (("sqpnp+LM", {"method": "sqpnp"}), ("epnp+LM", {"method": "epnp"}),
                         ("sqpnp no refine", {"method": "sqpnp", "refine": False})):
        start = time.perf_counter()
        results = [solve_pnp(MODEL, uv[i], cam, **kwargs) for i in range(n)]
        us = (time.perf_counter() - start) / n * 1e6
        e_r = np.degrees(quat_angle(np.array([r.q for r in results]), matrix_to_quat(R)))
        e_t = np.linalg.norm(np.array([r.t for r in results]) - t, axis=1) / np.linalg.norm(t, axis=1)
        rows.append((name, us, float(np.median(e_r)), float(np.median(e_t))))
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--solves", type=int, default=2000)
    parser.add_argument("--noise", type=float, default=1.0, help="pixel noise sigma")
    parser.add_argument("--smoke-test", action="store_true", help="a few solves, for tests")
    args = parser.parse_args()
    n = 20 if args.smoke_test else args.solves
    print(f"PnP, {len(MODEL)} keypoints, {n} solves, {args.noise} px noise, 1280x720 f=1258.6")
    print(f"{'solver':<18} {'us/solve':>9} {'med E_R deg':>12} {'med E_t_norm':>13}")
    for name, us, e_r, e_t in run(n, args.noise):
        print(f"{name:<18} {us:9.1f} {e_r:12.4f} {e_t:13.5f}")


if __name__ == "__main__":
    main()
