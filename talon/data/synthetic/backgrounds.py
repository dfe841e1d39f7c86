"""Far backgrounds: a star field and, for some sequences, the Earth's limb with its atmosphere.

Both are drawn once per sequence on canvases larger than the frame and sliced per frame at the sky shift of
the camera's rotation (`Trajectory.sky_shift`), so the sky moves consistently with the pointing drift and the
fly-around. Values are linear BGR radiance like the spacecraft's. A crop rendered on its own
(`talon.data.synthetic.crop_render`) takes the stars as points (`Stars.through`) and resamples the Earth canvas
(`earth_affine`), with the same composition (`blend`).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

EARTH_SCALE = 2  # the Earth canvas is drawn at 1/2 resolution: it is smooth, and a quarter of the work
STAR_BLUR = 0.6  # pixels: the stars' blur (about 1 px across)


@dataclass(frozen=True)
class Sky:
    """`stars (2H, 2W) float32`: a periodic star field tiled 2 x 2 (any shift is one slice); `earth` None or
    `(h, w, 4)` half-resolution BGR + coverage alpha with `earth_origin` the canvas pixel of image (0, 0) at
    zero shift."""

    stars: np.ndarray
    earth: np.ndarray | None
    earth_origin: tuple[int, int]

    def frame(self, shift: np.ndarray, width: int, height: int, earth_gain: float = 1.0) -> np.ndarray:
        """The background `(height, width, 3)` float32 for a sky shift `(2,)` in pixels."""
        sx, sy = int(round(shift[0])), int(round(shift[1]))
        ox, oy = (-sx) % width, (-sy) % height
        stars = self.stars[oy:oy + height, ox:ox + width]
        if self.earth is None:
            return blend(stars, None, earth_gain)
        ex = (self.earth_origin[0] - sx) // EARTH_SCALE
        ey = (self.earth_origin[1] - sy) // EARTH_SCALE
        h, w = height // EARTH_SCALE + 2, width // EARTH_SCALE + 2
        window = self.earth[ey:ey + h, ex:ex + w]
        # Upsample so that canvas pixel (ex, ey) lands on image (0, 0) (pixel centres at integers).
        up = cv2.resize(window, (w * EARTH_SCALE, h * EARTH_SCALE), interpolation=cv2.INTER_LINEAR)
        dx, dy = (self.earth_origin[0] - sx) % EARTH_SCALE, (self.earth_origin[1] - sy) % EARTH_SCALE
        return blend(stars, up[dy:dy + height, dx:dx + width], earth_gain)



def earth_affine(origin: tuple[int, int], shift: np.ndarray) -> np.ndarray:
    """The `2 x 3` affine from image pixels to the pixels of an Earth canvas with `origin` (`earth_limb`) at sky
    shift `shift (2,)`: where `Sky.frame` samples the canvas (pixel centres at integers), without its rounding of
    the shift."""
    ox, oy = np.asarray(origin, np.float64) - shift
    return np.array([[1.0 / EARTH_SCALE, 0.0, (ox + 0.5) / EARTH_SCALE - 0.5],
                     [0.0, 1.0 / EARTH_SCALE, (oy + 0.5) / EARTH_SCALE - 0.5]])


def blend(stars: np.ndarray, earth: np.ndarray | None, earth_gain: float) -> np.ndarray:
    """The background `(H, W, 3)`: stars `(H, W)` behind the Earth `(H, W, 4)` (BGR + coverage), or stars alone."""
    if earth is None:
        return cv2.cvtColor(stars, cv2.COLOR_GRAY2BGR)
    return stars[:, :, None] * (1.0 - earth[:, :, 3:]) + earth[:, :, :3] * earth_gain


@dataclass(frozen=True)
class Stars:
    """Point stars of a periodic `width x height` field: positions `x, y (N,)` in its pixels, `flux (N,)`."""

    x: np.ndarray
    y: np.ndarray
    flux: np.ndarray
    width: int
    height: int

    def canvas(self) -> np.ndarray:
        """The field `(2H, 2W)` float32, tiled 2 x 2 (any shift is one slice), each star blurred by `STAR_BLUR`."""
        base = np.zeros((self.height, self.width), np.float32)
        # Bilinear splat of each star, wrapping at the edges so the field tiles seamlessly.
        _splat(base, self.x, self.y, self.flux, wrap=True)
        return cv2.GaussianBlur(np.tile(base, (2, 2)), (0, 0), STAR_BLUR)

    def through(self, shift: np.ndarray, scale: float, offset: tuple[float, float], size: int) -> np.ndarray:
        """The stars at sky shift `shift (2,)` (rounded, as `Sky.frame` slices) seen through the crop
        `u_c = scale u + offset` of `size x size` pixels, `(size, size)` float32: each periodic copy that falls in
        the crop, splatted with the flux a crop pixel averages (`flux * scale^2`) and blurred by `STAR_BLUR * scale`."""
        out = np.zeros((size, size), np.float32)
        sx, sy = int(round(shift[0])), int(round(shift[1]))
        x, y = self.x + sx, self.y + sy  # image pixels of the copy k = 0 (`Sky.frame`: image u shows field u - s)
        lo = (np.array([-2.0, -2.0]) - offset) / scale  # the crop's window in image pixels, with a margin
        hi = (np.array([size + 1.0, size + 1.0]) - offset) / scale
        kx = range(int(np.floor((lo[0] - sx) / self.width)) - 1, int(np.ceil((hi[0] - sx) / self.width)) + 1)
        ky = range(int(np.floor((lo[1] - sy) / self.height)) - 1, int(np.ceil((hi[1] - sy) / self.height)) + 1)
        for i in kx:
            for j in ky:
                u, v = scale * (x + i * self.width) + offset[0], scale * (y + j * self.height) + offset[1]
                keep = (u > -2) & (u < size + 1) & (v > -2) & (v < size + 1)
                _splat(out, u[keep], v[keep], self.flux[keep] * scale**2, wrap=False)
        return cv2.GaussianBlur(out, (0, 0), STAR_BLUR * scale)


def _splat(image: np.ndarray, x: np.ndarray, y: np.ndarray, flux: np.ndarray, wrap: bool) -> None:
    """Add point fluxes at `(x, y)` to `image (H, W)` with bilinear weights, in place: wrapping at the edges, or
    dropping what falls outside."""
    h, w = image.shape
    x0, y0 = np.floor(x).astype(int), np.floor(y).astype(int)
    fx, fy = x - x0, y - y0
    for dx, dy, wgt in ((0, 0, (1 - fx) * (1 - fy)), (1, 0, fx * (1 - fy)), (0, 1, (1 - fx) * fy), (1, 1, fx * fy)):
        cols, rows = x0 + dx, y0 + dy
        if wrap:
            np.add.at(image, (rows % h, cols % w), (flux * wgt).astype(np.float32))
        else:
            inside = (cols >= 0) & (cols < w) & (rows >= 0) & (rows < h)
            np.add.at(image, (rows[inside], cols[inside]), (flux * wgt)[inside].astype(np.float32))


def draw_stars(rng: np.random.Generator, width: int, height: int, density: float) -> Stars:
    """A periodic `width x height` field of `density` stars per megapixel with power-law brightness."""
    n = rng.poisson(density * width * height / 1e6)
    x, y = rng.uniform(0, width, n), rng.uniform(0, height, n)
    return Stars(x=x, y=y, flux=np.minimum(0.05 * rng.pareto(1.3, n) + 0.03, 4.0), width=width, height=height)


def star_field(rng: np.random.Generator, width: int, height: int, density: float) -> np.ndarray:
    """Periodic star field `(2H, 2W)`: `density` stars per megapixel, power-law brightness, ~1 px blur."""
    return draw_stars(rng, width, height, density).canvas()


def _fractal_noise(rng: np.random.Generator, width: int, height: int, octaves: int = 5) -> np.ndarray:
    """`(height, width)` smooth noise in about [0, 1]: cubic upsamplings of random grids, halving amplitude."""
    out = np.zeros((height, width), np.float32)
    total = 0.0
    for o in range(octaves):
        cells = 3 * 2**o
        grid = rng.random((cells, max(2, cells * width // max(height, 1)))).astype(np.float32)
        out += 0.5**o * cv2.resize(grid, (width, height), interpolation=cv2.INTER_CUBIC)
        total += 0.5**o
    return out / total


def earth_limb(rng: np.random.Generator, width: int, height: int,
               shifts: np.ndarray) -> tuple[np.ndarray, tuple[int, int]]:
    """An Earth disk whose limb crosses the view, on a half-resolution canvas covering every shifted frame.

    Returns `(canvas (h, w, 4), origin)`: BGR + alpha, and the canvas pixel (full resolution) of image (0, 0).
    The limb is a circle of radius 2 to 6 image widths (LEO altitudes), its normal in a random direction and
    its distance from the image centre such that the Earth fills from none to about half of the frame."""
    lo, hi = np.floor(shifts.min(0)).astype(int), np.ceil(shifts.max(0)).astype(int)
    pad = 4 * EARTH_SCALE
    origin = (int(hi[0]) + pad, int(hi[1]) + pad)
    cw = (width + hi[0] - lo[0] + 2 * pad) // EARTH_SCALE + 4
    ch = (height + hi[1] - lo[1] + 2 * pad) // EARTH_SCALE + 4
    radius = rng.uniform(2.0, 6.0) * width / EARTH_SCALE
    normal_angle = rng.uniform(0, 2 * np.pi)
    n = np.array([np.cos(normal_angle), np.sin(normal_angle)])
    image_centre = (np.array(origin) + np.array([width, height]) / 2) / EARTH_SCALE
    limb_offset = rng.uniform(-0.5, 0.15) * height / EARTH_SCALE  # > 0: the limb passes beyond the centre
    centre = image_centre - n * (radius - limb_offset)
    yy, xx = np.mgrid[0:ch, 0:cw].astype(np.float32)
    r = np.hypot(xx - centre[0], yy - centre[1])
    depth = np.clip((radius - r) / (0.04 * radius), 0.0, 1.0)  # 0 at the limb, 1 well inside the disk

    clouds = np.clip((_fractal_noise(rng, cw, ch) - 0.42) * 4.0, 0.0, 1.0)
    land = np.clip((_fractal_noise(rng, cw, ch) - 0.55) * 4.0, 0.0, 1.0)
    ocean = np.array([0.42, 0.22, 0.06], np.float32)
    ground = ocean * (1 - land[..., None]) + np.array([0.16, 0.30, 0.32], np.float32) * land[..., None]
    surface = ground * (1 - clouds[..., None]) + np.float32(0.9) * clouds[..., None]
    # Limb: the surface darkens and hazes into blue towards the edge; a thin glow extends beyond it.
    haze = np.array([0.9, 0.55, 0.3], np.float32)
    mu = np.sqrt(depth)[..., None]
    surface = surface * (0.5 + 0.5 * mu) + haze * (1 - mu) * 0.6 * (r < radius)[..., None]
    glow = np.exp(-np.maximum(r - radius, 0.0) / (0.0015 * radius))[..., None] * (r >= radius)[..., None]
    alpha = np.clip((radius - r) + 0.5, 0.0, 1.0)[..., None]  # anti-aliased disk edge
    bgr = surface * alpha + haze * glow * 0.8
    canvas = np.concatenate([bgr * rng.uniform(0.55, 1.0), np.maximum(alpha, glow * 0.8)], axis=2)
    return canvas.astype(np.float32), origin
