"""Relative trajectories at a fixed frame rate: a torque-free tumbling target and a chaser camera that
approaches, retreats or flies around it while tracking it with some pointing drift.

Frames: the inertial frame is the nominal camera frame of the first frame; the target sits at its origin.
Pose (body -> camera) `R = R_ci R_ib`, `t = R_ci (0 - c)` with `R_ib` the target's attitude (body ->
inertial), `R_ci` the camera's (inertial -> camera) and `c` the camera position. Ranges are `||t||`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from talon.data.synthetic.config import SynthConfig
from talon.geometry.rotations import random_rotations

# Principal moments (normalised) of a bus with long wings along y: smallest about y, largest about z.
INERTIA = np.array([1.0, 0.35, 1.15])
SUBSTEPS = 8  # RK4 steps per frame for Euler's equations


@dataclass(frozen=True)
class Trajectory:
    """One sequence: `R (F, 3, 3)`, `t (F, 3)` metres (body -> camera); `sun (F, 3)` unit vectors towards the
    sun in the camera frame; `sky_shift (F, 2)` pixels by which the far background (stars, Earth) has moved in
    the image since frame 0; `profile` the range profile's name."""

    R: np.ndarray
    t: np.ndarray
    sun: np.ndarray
    sky_shift: np.ndarray
    profile: str


def tumble(rng: np.random.Generator, frames: int, fps: float, rate_deg_s: tuple[float, float],
           nutation_deg: tuple[float, float]) -> np.ndarray:
    """Target attitudes `R_ib (F, 3, 3)` of a torque-free rigid body (Euler's equations, RK4).

    The initial angular velocity makes an angle drawn from `nutation_deg` with the major or the minor principal
    axis (the two stable spins), so the spin axis nutates and precesses as a real tumbling body's does."""

    # Plain floats, not 3-vectors of numpy: the integration is thousands of tiny steps, where numpy's per-call
    # cost is all the cost. The operations and their order are numpy's (`np.cross`, then the RK4 sums), so the
    # attitudes are the same to the last bit.
    i0, i1, i2 = INERTIA.tolist()

    def omega_dot(w: list[float]) -> tuple[float, float, float]:
        """Euler's equations, `I w' = (I w) x w`, for a diagonal inertia `I`."""
        a0, a1, a2 = i0 * w[0], i1 * w[1], i2 * w[2]
        return (a1 * w[2] - a2 * w[1]) / i0, (a2 * w[0] - a0 * w[2]) / i1, (a0 * w[1] - a1 * w[0]) / i2

    axis = np.eye(3)[rng.choice([2, 1])]
    beta, phi = np.radians(rng.uniform(*nutation_deg)), rng.uniform(0, 2 * np.pi)
    others = np.eye(3)[[i for i in range(3) if axis[i] == 0]]
    direction = np.cos(beta) * axis + np.sin(beta) * (np.cos(phi) * others[0] + np.sin(phi) * others[1])
    w = (np.radians(rng.uniform(*rate_deg_s)) * direction * rng.choice([-1.0, 1.0])).tolist()
    R = random_rotations(1, rng)[0]
    dt = 1.0 / (fps * SUBSTEPS)
    half, sixth = dt / 2, dt / 6
    mids = []  # the rate at each substep's midpoint: w evolves on its own, whatever the attitude
    for _ in range(frames * SUBSTEPS):
        k1 = omega_dot(w)
        k2 = omega_dot([w[i] + half * k1[i] for i in range(3)])
        k3 = omega_dot([w[i] + half * k2[i] for i in range(3)])
        k4 = omega_dot([w[i] + dt * k3[i] for i in range(3)])
        mids.append([w[i] + half * k2[i] for i in range(3)])
        w = [w[i] + sixth * (k1[i] + 2 * k2[i] + 2 * k3[i] + k4[i]) for i in range(3)]
    steps = Rotation.from_rotvec(np.array(mids) * dt).as_matrix()  # (F * SUBSTEPS, 3, 3)
    out = np.empty((frames, 3, 3))
    for f in range(frames):
        out[f] = R
        for step in steps[f * SUBSTEPS:(f + 1) * SUBSTEPS]:
            R = R @ step  # body-frame rate: dR/dt = R [w]x
    return out


def range_profile(rng: np.random.Generator, profile: str, frames: int, r_min: float, r_max: float) -> np.ndarray:
    """Ranges `(F,)` in metres within `[r_min, r_max]`, log-spaced so near and far get similar shares.

    approach: from the far third to the near third with a smooth start and stop; retreat: the reverse;
    fly_around: a roughly constant range anywhere in the span."""
    lo, hi = np.log(r_min), np.log(r_max)
    s = np.linspace(0.0, 1.0, frames)
    if profile == "fly_around":
        centre = rng.uniform(lo + 0.05 * (hi - lo), hi - 0.05 * (hi - lo))
        log_r = centre + 0.04 * (hi - lo) * np.sin(2 * np.pi * s + rng.uniform(0, 2 * np.pi))
    else:
        far, near = lo + (hi - lo) * rng.uniform(0.7, 1.0), lo + (hi - lo) * rng.uniform(0.0, 0.3)
        ease = s * s * (3 - 2 * s)
        start, end = (far, near) if profile == "approach" else (near, far)
        log_r = start + (end - start) * ease
    return np.exp(np.clip(log_r, lo, hi))


def _smooth_curve(rng: np.random.Generator, s: np.ndarray) -> np.ndarray:
    """A smooth random curve in [-1, 1] over `s in [0, 1]`: an offset plus two slow sinusoids."""
    freq = rng.uniform(0.2, 1.2, 2)
    phase = rng.uniform(0, 2 * np.pi, 2)
    weights = rng.dirichlet([1.0, 1.0, 1.0])
    return (weights[0] * rng.uniform(-1, 1) + weights[1] * np.sin(2 * np.pi * freq[0] * s + phase[0])
            + weights[2] * np.sin(2 * np.pi * freq[1] * s + phase[1]))


def _rotation_from_z(d: np.ndarray) -> np.ndarray:
    """`(F, 3, 3)`: the smallest rotations taking +z to the unit vectors `d (F, 3)`."""
    z = np.array([0.0, 0.0, 1.0])
    axis = np.cross(z, d)
    angle = np.arctan2(np.linalg.norm(axis, axis=1), d @ z)
    norm = np.maximum(np.linalg.norm(axis, axis=1, keepdims=True), 1e-12)
    return Rotation.from_rotvec(axis / norm * angle[:, None]).as_matrix()


def make_trajectory(rng: np.random.Generator, cfg: SynthConfig, diameter: float) -> Trajectory:
    """Draw one sequence's relative motion. Ranges lie within `[range_min, range_max] * diameter`."""
    frames, camera = cfg.frames, cfg.camera
    profile = str(rng.choice(cfg.profiles))
    rho = range_profile(rng, profile, frames, cfg.range_min * diameter, cfg.range_max * diameter)
    R_ib = tumble(rng, frames, cfg.fps, cfg.tumble_rate_deg_s, cfg.nutation_deg)
    s = np.linspace(0.0, 1.0, frames)

    # Nominal pointing: the camera looks at the target; flying around rotates it about an axis across the view.
    theta = np.zeros(frames)
    orbit_axis = np.array([np.cos(a := rng.uniform(0, 2 * np.pi)), np.sin(a), 0.0])
    if profile == "fly_around":
        theta = np.radians(rng.uniform(*cfg.fly_around_deg)) * rng.choice([-1.0, 1.0]) * s
    R_nom = Rotation.from_rotvec(-theta[:, None] * orbit_axis).as_matrix()  # inertial -> nominal camera

    # Pointing drift: the target wanders around the image centre, less where it is large in the image.
    half = np.array([camera.width, camera.height]) / 2.0
    radius_px = 0.5 * diameter * cfg.focal_px / rho  # (F,)
    room = np.maximum(half[None, :] - 0.8 * radius_px[:, None], 0.03 * half[None, :])
    offset = np.stack([_smooth_curve(rng, s), _smooth_curve(rng, s)], axis=1) * np.minimum(cfg.drift * half, room)
    d = np.concatenate([offset / cfg.focal_px, np.ones((frames, 1))], axis=1)
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    R_ci = _rotation_from_z(d) @ R_nom  # the drift rotation E maps +z to d, so t = R_ci (-c) = rho d

    # Sun: fixed in the inertial frame at a phase angle (sun - target - camera) drawn from `sun_phase_deg`;
    # beyond ~90 degrees the camera sees mostly the unlit side.
    phase, az = np.radians(rng.uniform(*cfg.sun_phase_deg)), rng.uniform(0, 2 * np.pi)
    sun_i = np.array([np.sin(phase) * np.cos(az), np.sin(phase) * np.sin(az), -np.cos(phase)])
    # The sky direction seen at the image centre in frame 0, followed through the camera's rotation.
    sky = np.einsum("fij,j->fi", R_ci, R_ci[0].T @ np.array([0.0, 0.0, 1.0]))
    sky_shift = cfg.focal_px * sky[:, :2] / np.maximum(sky[:, 2:], 1e-3)
    return Trajectory(R=R_ci @ R_ib, t=rho[:, None] * d, sun=np.einsum("fij,j->fi", R_ci, sun_i),
                      sky_shift=sky_shift, profile=profile)
