"""Surface materials: colours, specular response and the procedural textures (crinkled MLI, solar cells).

Colours are BGR (OpenCV's channel order, so rendered images go to `cv2.imencode` without a swap), linear
reflectances in [0, 1]. Shading is Lambert + Blinn-Phong; MLI is mostly specular with a crinkled normal field,
solar cells are dark and glossy with bright gaps between cells. The textures' per-pixel look-ups
(`crinkle_at`, `cell_pattern`) are compiled with the shading loop, in `talon.data.synthetic.shading`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

MATERIALS = ("mli_gold", "mli_silver", "solar_cell", "panel_back", "white_paint", "black_anodised")
PLAIN, CRINKLE, CELLS = 0, 1, 2

# name: (diffuse BGR, specular BGR, shininess, texture)
_TABLE = {
    "mli_gold": ((0.06, 0.22, 0.36), (0.35, 0.80, 1.00), 25.0, CRINKLE),
    "mli_silver": ((0.22, 0.22, 0.23), (0.95, 0.95, 0.95), 25.0, CRINKLE),
    "solar_cell": ((0.16, 0.06, 0.03), (0.55, 0.55, 0.60), 250.0, CELLS),
    "panel_back": ((0.30, 0.30, 0.31), (0.05, 0.05, 0.05), 8.0, PLAIN),
    "white_paint": ((0.80, 0.80, 0.78), (0.10, 0.10, 0.10), 10.0, PLAIN),
    "black_anodised": ((0.05, 0.05, 0.05), (0.30, 0.30, 0.30), 30.0, PLAIN),
}
DIFFUSE = np.array([_TABLE[m][0] for m in MATERIALS], np.float32)  # (M, 3)
SPECULAR = np.array([_TABLE[m][1] for m in MATERIALS], np.float32)  # (M, 3)
SHININESS = np.array([_TABLE[m][2] for m in MATERIALS], np.float32)  # (M,)
TEXTURE = np.array([_TABLE[m][3] for m in MATERIALS])  # (M,)

CELL_SIZE = (0.15, 0.10)  # metres along the wing's two texture axes
CELL_GAP = 0.06  # fraction of a cell taken by the bright gap / bus bar
CELL_GAP_ALBEDO = np.array([0.55, 0.55, 0.58], np.float32)


@dataclass(frozen=True)
class CrinkleTexture:
    """A tileable Voronoi patchwork: each facet of crumpled foil has its own tilt and brightness.

    `tilt (T, T, 2)` perturbs the normal along the face's two texture axes, `albedo (T, T)` scales the colour;
    one texel is `texel` metres on the surface."""

    tilt: np.ndarray
    albedo: np.ndarray
    texel: float


def crinkle_texture(seed: int = 7, size: int = 256, texel: float = 0.004, facets: int = 700) -> CrinkleTexture:
    """Build the foil texture: `facets` Voronoi cells on a periodic `size x size` grid (about 4 cm each)."""
    rng = np.random.default_rng(seed)
    sites = rng.uniform(0, size, (facets, 2))
    grid = np.stack(np.meshgrid(np.arange(size), np.arange(size)), -1).reshape(-1, 2) + 0.5
    _, cell = cKDTree(sites, boxsize=size).query(grid)
    tilts = rng.normal(0.0, 0.3, (facets, 2)).astype(np.float32)
    albedo = rng.uniform(0.75, 1.2, facets).astype(np.float32)
    return CrinkleTexture(tilt=tilts[cell].reshape(size, size, 2), albedo=albedo[cell].reshape(size, size),
                          texel=texel)
