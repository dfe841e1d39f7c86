"""The tumbling target's attitudes against the closed form of a spin about a principal axis."""

import numpy as np
from scipy.spatial.transform import Rotation

from talon.data.synthetic.trajectory import INERTIA, tumble


def test_a_spin_about_a_principal_axis_turns_at_its_rate_and_nothing_else():
    """No nutation: the rate lies on the major (z) or minor (y) axis, Euler's equations keep it there, and frame
    `f` is `R_0 exp(f w / fps)` (body-frame rate)."""
    fps, frames = 10.0, 12
    R = tumble(np.random.default_rng(4), frames, fps, (6.0, 6.0), (0.0, 0.0))
    relative = np.einsum("ji,fjk->fik", R[0], R)  # R_0^T R_f: (F, 3, 3)
    rotvec = Rotation.from_matrix(relative).as_rotvec()  # (F, 3)
    axis = rotvec[-1] / np.linalg.norm(rotvec[-1])
    assert np.isclose(np.abs(axis).max(), 1.0, atol=1e-9) and np.argmax(np.abs(axis)) in (1, 2)
    np.testing.assert_allclose(np.linalg.norm(rotvec, axis=1), np.radians(6.0) * np.arange(frames) / fps, atol=1e-9)


def test_a_nutating_spin_keeps_its_energy_and_angular_momentum():
    """Torque-free motion: in the inertial frame the angular momentum `R I w` is constant, so the body-frame
    rates recovered from consecutive attitudes keep `|I w|` and `w . I w` (to the integrator's accuracy)."""
    fps, frames = 50.0, 40
    R = tumble(np.random.default_rng(7), frames, fps, (10.0, 10.0), (30.0, 30.0))
    w = Rotation.from_matrix(np.einsum("fji,fjk->fik", R[:-1], R[1:])).as_rotvec() * fps  # (F-1, 3) mean rates
    momentum = np.einsum("fij,fj->fi", R[:-1], INERTIA * w)  # inertial frame
    assert np.abs(momentum - momentum.mean(0)).max() < 1e-3 * np.linalg.norm(momentum.mean(0))
    energy = np.einsum("fi,fi->f", w, INERTIA * w)
    assert np.abs(energy - energy.mean()).max() < 1e-3 * energy.mean()
