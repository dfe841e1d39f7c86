"""Per-pixel lighting of the rasterised spacecraft: sun (Lambert + Blinn-Phong), ambient light, shadows, and
the material textures (crinkled MLI normals, solar-cell grid).

All vectors are in the camera frame; colours BGR, linear radiance where 1 is a white Lambertian surface facing
the full sun.

Why hand-written loops (numba): no library shades this model on the CPU (textures looked up per pixel, a
shadow map, two-sided faces), and as numpy array expressions over the ~10k pixels of a crop the shading was a
few dozen passes with their temporaries, most of a frame's cost. One compiled pass per pixel does the same
arithmetic (float64, the per-face tables gathered in Python). Every table is an argument, never a global: a
compiled function cached on disk (`cache=True`) is only re-compiled when its own file changes.
"""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np

from talon.data.synthetic.materials import (
    CELL_GAP,
    CELL_GAP_ALBEDO,
    CELL_SIZE,
    CELLS,
    CRINKLE,
    DIFFUSE,
    SHININESS,
    SPECULAR,
    TEXTURE,
    CrinkleTexture,
)
from talon.data.synthetic.spacecraft import Mesh
from talon.geometry.camera import Camera

CELL_GAP_SPECULAR = 0.2  # the specular share left in a solar cell's gap (bus bar)


@dataclass(frozen=True)
class Lighting:
    """`sun (3,)`: unit vector towards the sun, camera frame; `intensity`: sun scale (1 full sun, ~0 in
    eclipse); `ambient (3,)`: BGR ambient (earthshine and scattered light)."""

    sun: np.ndarray
    intensity: float
    ambient: np.ndarray


@dataclass(frozen=True)
class ShadowTable:
    """An orthographic shadow map as the shading loop reads it: `height (T, T) float32` towards the sun (-inf
    where nothing is), `axes (3, 3)` its rows `e1, e2, sun` in the body frame, `radius` (the map spans
    `[-radius, radius]` along `e1`, `e2`) and `texel` metres."""

    height: np.ndarray
    axes: np.ndarray
    radius: float
    texel: float


NO_SHADOW = ShadowTable(height=np.full((1, 1), -np.inf, np.float32), axes=np.eye(3), radius=0.0, texel=1.0)


def shade(face: np.ndarray, inv_depth: np.ndarray, x0: int, y0: int, normals_cam: np.ndarray, R: np.ndarray,
          t: np.ndarray, mesh: Mesh, camera: Camera, lighting: Lighting, crinkle: CrinkleTexture,
          shadow: ShadowTable | None) -> np.ndarray:
    """Radiance `(h, w, 3) float32` of an image box whose pixel `(0, 0)` is image pixel `(x0, y0)`: 0 where
    `face` is -1.

    face, inv_depth: `(h, w)` face index (-1 on background) and `1/z` of each pixel.
    normals_cam: `(F, 3)` face normals in the camera frame, already turned towards the camera for two-sided faces.
    shadow: the sun's shadow map, or None for no shadows.
    """
    K = camera.K
    tex = TEXTURE[mesh.material]  # (F,) the per-face tables the loop reads
    shadow = shadow or NO_SHADOW
    out = np.zeros((*face.shape, 3), np.float32)
    _shade(face, inv_depth, float(x0), float(y0), np.array([K[0, 0], K[1, 1], K[0, 2], K[1, 2]]),
           np.ascontiguousarray(R, np.float64), np.asarray(t, np.float64), np.ascontiguousarray(normals_cam),
           mesh.tangents @ R.T, mesh.origins, mesh.tangents, tex == CRINKLE, tex == CELLS, DIFFUSE[mesh.material],
           SPECULAR[mesh.material], SHININESS[mesh.material].astype(np.float64), crinkle.tilt, crinkle.albedo,
           float(crinkle.texel), np.asarray(CELL_SIZE), float(CELL_GAP), CELL_GAP_ALBEDO,
           np.asarray(lighting.sun, np.float64), float(lighting.intensity),
           np.asarray(lighting.ambient, np.float64), shadow.height, shadow.axes, shadow.radius, shadow.texel, out)
    return out


@numba.njit(cache=True, nogil=True)
def _shade(face: np.ndarray, inv_depth: np.ndarray, x0: float, y0: float, K: np.ndarray, R: np.ndarray,
           t: np.ndarray, normals_cam: np.ndarray, tangents_cam: np.ndarray, origins: np.ndarray,
           tangents: np.ndarray, foil: np.ndarray, cell: np.ndarray, diffuse: np.ndarray, specular: np.ndarray,
           shininess: np.ndarray, tilt: np.ndarray, albedo: np.ndarray, crinkle_texel: float, cell_size: np.ndarray,
           cell_gap: float, gap_albedo: np.ndarray, sun: np.ndarray, intensity: float, ambient: np.ndarray,
           height: np.ndarray, axes: np.ndarray, radius: float, texel: float, out: np.ndarray) -> None:
    """`shade`'s loop over the box's pixels: `K` is `(fx, fy, cx, cy)`, the per-face tables are `(F, ...)`
    (`normals_cam`, `tangents_cam` turned into the camera frame), `out (h, w, 3)` is written where `face >= 0`."""
    fx, fy, cx, cy = K[0], K[1], K[2], K[3]
    d, s = np.empty(3), np.empty(3)
    for row in range(face.shape[0]):
        for col in range(face.shape[1]):
            f = face[row, col]
            if f < 0:
                continue
            z = np.float64(np.float32(1.0) / inv_depth[row, col])
            p0, p1, p2 = (col + x0 - cx) / fx * z, (row + y0 - cy) / fy * z, z
            # The body point R^T (p - t), and its texture coordinates (metres along the face's two axes).
            q0, q1, q2 = p0 - t[0], p1 - t[1], p2 - t[2]
            w0 = q0 * R[0, 0] + q1 * R[1, 0] + q2 * R[2, 0]
            w1 = q0 * R[0, 1] + q1 * R[1, 1] + q2 * R[2, 1]
            w2 = q0 * R[0, 2] + q1 * R[1, 2] + q2 * R[2, 2]
            b0, b1, b2 = w0 - origins[f, 0], w1 - origins[f, 1], w2 - origins[f, 2]
            tu = b0 * tangents[f, 0, 0] + b1 * tangents[f, 0, 1] + b2 * tangents[f, 0, 2]
            tv = b0 * tangents[f, 1, 0] + b1 * tangents[f, 1, 1] + b2 * tangents[f, 1, 2]
            n0, n1, n2 = normals_cam[f, 0], normals_cam[f, 1], normals_cam[f, 2]
            for ch in range(3):
                d[ch], s[ch] = diffuse[f, ch], specular[f, ch]
            if foil[f]:
                a0, a1, gain = crinkle_at(tilt, albedo, crinkle_texel, tu, tv)
                n0 += a0 * tangents_cam[f, 0, 0] + a1 * tangents_cam[f, 1, 0]
                n1 += a0 * tangents_cam[f, 0, 1] + a1 * tangents_cam[f, 1, 1]
                n2 += a0 * tangents_cam[f, 0, 2] + a1 * tangents_cam[f, 1, 2]
                norm = max(np.sqrt(n0 * n0 + n1 * n1 + n2 * n2), 1e-12)
                n0, n1, n2 = n0 / norm, n1 / norm, n2 / norm
                for ch in range(3):
                    d[ch], s[ch] = np.float32(d[ch] * gain), np.float32(s[ch] * gain)
            elif cell[f]:
                gap, tint = cell_pattern(tu, tv, cell_size[0], cell_size[1], cell_gap)
                for ch in range(3):
                    d[ch] = gap_albedo[ch] if gap else np.float32(d[ch] * tint)
                    s[ch] = np.float32(s[ch] * (CELL_GAP_SPECULAR if gap else 1.0))
            nl = n0 * sun[0] + n1 * sun[1] + n2 * sun[2]
            # A facet tilted towards the sun on a face turned away from it is still in the face's own shadow.
            lit = nl > 0 and normals_cam[f, 0] * sun[0] + normals_cam[f, 1] * sun[1] + normals_cam[f, 2] * sun[2] > 0
            if lit:
                lit = not in_shadow(height, axes, radius, texel, w0, w1, w2, nl)
            glint = 0.0  # the specular term, only where the sun reaches
            if lit:
                dist = np.sqrt(p0 * p0 + p1 * p1 + p2 * p2)
                h0, h1, h2 = sun[0] - p0 / dist, sun[1] - p1 / dist, sun[2] - p2 / dist  # view + sun
                hn = max(np.sqrt(h0 * h0 + h1 * h1 + h2 * h2), 1e-12)
                glint = min(max((n0 * h0 + n1 * h1 + n2 * h2) / hn, 0.0), 1.0) ** shininess[f]
            for ch in range(3):
                direct = d[ch] * max(nl, 0.0) + s[ch] * glint if lit else 0.0
                out[row, col, ch] = intensity * direct + d[ch] * ambient[ch]


@numba.njit(cache=True, nogil=True)
def in_shadow(height: np.ndarray, axes: np.ndarray, radius: float, texel: float, p0: float, p1: float, p2: float,
              cos_sun: float) -> bool:
    """Whether body point `(p0, p1, p2)`, on a surface with `n . L = cos_sun`, lies below the shadow map
    (`ShadowTable`'s `height`, `axes`, `radius`, `texel`)."""
    last = height.shape[0] - 1
    i = min(max(int((p0 * axes[0, 0] + p1 * axes[0, 1] + p2 * axes[0, 2] + radius) / texel), 0), last)
    j = min(max(int((p0 * axes[1, 0] + p1 * axes[1, 1] + p2 * axes[1, 2] + radius) / texel), 0), last)
    # Bias against self-shadowing "acne": the map's height error grows with the slope tan(angle to the sun).
    slope = np.sqrt(min(max(1.0 - cos_sun * cos_sun, 0.0), 1.0)) / max(cos_sun, 0.1)
    return height[j, i] > p0 * axes[2, 0] + p1 * axes[2, 1] + p2 * axes[2, 2] + texel * (1.5 + slope)


@numba.njit(cache=True, nogil=True)
def shadowed_points(height: np.ndarray, axes: np.ndarray, radius: float, texel: float, points: np.ndarray,
                    cos_sun: np.ndarray) -> np.ndarray:
    """`in_shadow` of body points `(N, 3)` with their `n . L` `cos_sun (N,)` -> `(N,)` bool."""
    out = np.empty(points.shape[0], np.bool_)
    for k in range(points.shape[0]):
        out[k] = in_shadow(height, axes, radius, texel, points[k, 0], points[k, 1], points[k, 2], cos_sun[k])
    return out


@numba.njit(cache=True, nogil=True)
def crinkle_at(tilt: np.ndarray, albedo: np.ndarray, texel: float, u: float, v: float) -> tuple[float, float, float]:
    """The foil (`CrinkleTexture`'s `tilt (T, T, 2)`, `albedo (T, T)`, `texel`) at surface coordinates `(u, v)`
    metres -> its tilt along the face's two texture axes and its albedo factor (nearest texel, tiled)."""
    size = albedo.shape[0]
    i, j = int(np.floor(u / texel)) % size, int(np.floor(v / texel)) % size
    return tilt[j, i, 0], tilt[j, i, 1], albedo[j, i]


@numba.njit(cache=True, nogil=True)
def cell_pattern(u: float, v: float, cell_u: float, cell_v: float, gap: float) -> tuple[bool, float]:
    """Solar-cell grid (cells `cell_u x cell_v` metres, `gap` of a cell taken by the gap) at surface coordinates
    `(u, v)` metres -> (in the gap, the cell's shade factor)."""
    cu, cv = u / cell_u, v / cell_v
    iu, iv = int(np.floor(cu)), int(np.floor(cv))
    # A cheap integer hash gives each cell a slightly different tint, as real cells differ.
    h = (iu * 73856093) ^ (iv * 19349663)
    return (cu - iu < gap) or (cv - iv < gap), np.float32(0.85 + 0.3 * ((h % 1000) / 1000.0))
