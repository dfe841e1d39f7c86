"""Per-pixel lighting of the rasterised spacecraft: sun (Lambert + Blinn-Phong), ambient light, shadows, and
the material textures (crinkled MLI normals, solar-cell grid).

All vectors are in the camera frame; colours BGR, linear radiance where 1 is a white Lambertian surface facing
the full sun.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from talon.data.synthetic.materials import (
    CELL_GAP_ALBEDO,
    CELLS,
    CRINKLE,
    DIFFUSE,
    SHININESS,
    SPECULAR,
    TEXTURE,
    CrinkleTexture,
    cell_pattern,
)
from talon.data.synthetic.spacecraft import Mesh
from talon.geometry.camera import Camera


@dataclass(frozen=True)
class Lighting:
    """`sun (3,)`: unit vector towards the sun, camera frame; `intensity`: sun scale (1 full sun, ~0 in
    eclipse); `ambient (3,)`: BGR ambient (earthshine and scattered light)."""

    sun: np.ndarray
    intensity: float
    ambient: np.ndarray


def _normalize(v: np.ndarray) -> np.ndarray:
    return v / np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), 1e-12)


def shade(face: np.ndarray, u: np.ndarray, v: np.ndarray, inv_depth: np.ndarray, normals_cam: np.ndarray,
          R: np.ndarray, t: np.ndarray, mesh: Mesh, camera: Camera, lighting: Lighting, crinkle: CrinkleTexture,
          shadowed: Callable[[np.ndarray, np.ndarray], np.ndarray] | None) -> np.ndarray:
    """Radiance `(N, 3)` of `N` spacecraft pixels.

    face, u, v, inv_depth: `(N,)` face index, image pixel coordinates and `1/z` of each pixel.
    normals_cam: `(F, 3)` face normals in the camera frame, already turned towards the camera for two-sided faces.
    shadowed: `(points_body (N, 3), n.L (N,)) -> (N,) bool`, or None for no shadows.
    """
    K = camera.K
    z = 1.0 / inv_depth
    p_cam = np.stack([(u - K[0, 2]) / K[0, 0] * z, (v - K[1, 2]) / K[1, 1] * z, z], axis=-1)  # (N, 3)
    view = -p_cam / np.linalg.norm(p_cam, axis=-1, keepdims=True)
    p_body = (p_cam - t) @ R  # R^T (p - t), row-vector form
    rel = p_body - mesh.origins[face]
    uv = np.einsum("nc,nkc->nk", rel, mesh.tangents[face])  # (N, 2) metres on the face
    mat = mesh.material[face]
    tex = TEXTURE[mat]
    n = normals_cam[face].astype(np.float64)
    diffuse = DIFFUSE[mat].copy()
    specular = SPECULAR[mat].copy()

    foil = np.flatnonzero(tex == CRINKLE)
    if foil.size:
        tilt, albedo = crinkle.sample(uv[foil])
        # Turned per face, then gathered per pixel: the same products (one per face, not one per pixel).
        tangents_cam = (mesh.tangents @ R.T)[face[foil]]  # (n, 2, 3)
        n[foil] = _normalize(n[foil] + np.einsum("nk,nkc->nc", tilt, tangents_cam))
        diffuse[foil] *= albedo[:, None]
        specular[foil] *= albedo[:, None]
    cells = np.flatnonzero(tex == CELLS)
    if cells.size:
        gap, tint = cell_pattern(uv[cells])
        diffuse[cells] = np.where(gap[:, None], CELL_GAP_ALBEDO, diffuse[cells] * tint[:, None])
        specular[cells] *= np.where(gap, 0.2, 1.0)[:, None]

    sun = np.asarray(lighting.sun, np.float64)
    nl = n @ sun
    # A facet tilted towards the sun on a face turned away from it is still in the face's own shadow.
    lit = (nl > 0) & (normals_cam[face] @ sun > 0)
    if shadowed is not None and lit.any():
        idx = np.flatnonzero(lit)
        lit[idx] = ~shadowed(p_body[idx], nl[idx])
    half = _normalize(view + sun)
    nh = np.clip(np.einsum("nc,nc->n", n, half), 0.0, 1.0)
    glint = np.power(nh, SHININESS[mat])
    direct = diffuse * np.maximum(nl, 0.0)[:, None] + specular * glint[:, None]
    radiance = lighting.intensity * np.where(lit[:, None], direct, 0.0) + diffuse * lighting.ambient
    return radiance.astype(np.float32)
