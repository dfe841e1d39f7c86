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
import numba
import numpy as np

EARTH_SCALE = 2  # the Earth canvas is drawn at 1/2 resolution: it is smooth, and a quarter of the work
STAR_BLUR = 0.6  # pixels: the stars' blur (about 1 px across)
OCEAN = np.array([0.42, 0.22, 0.06], np.float32)  # BGR colours of the Earth's surface
LAND = np.array([0.16, 0.30, 0.32], np.float32)
HAZE = np.array([0.9, 0.55, 0.3], np.float32)  # the atmosphere at the limb
CLOUD = 0.9  # the clouds' grey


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
        _splat(base, self.x, self.y, self.flux, 1.0, 0.0, 0.0, self.width, self.height, 0, 1, 0, 1, True)
        return cv2.GaussianBlur(np.tile(base, (2, 2)), (0, 0), STAR_BLUR)

    def through(self, shift: np.ndarray, scale: float, offset: tuple[float, float], size: int) -> np.ndarray:
        """The stars at sky shift `shift (2,)` (rounded, as `Sky.frame` slices) seen through the crop
        `u_c = scale u + offset` of `size x size` pixels, `(size, size)` float32: each periodic copy that falls in
        the crop, splatted with the flux a crop pixel averages (`flux * scale^2`) and blurred by `STAR_BLUR * scale`."""
        out = np.zeros((size, size), np.float32)
        sx, sy = int(round(shift[0])), int(round(shift[1]))
        lo = (np.array([-2.0, -2.0]) - offset) / scale  # the crop's window in image pixels, with a margin
        hi = (np.array([size + 1.0, size + 1.0]) - offset) / scale
        kx = (int(np.floor((lo[0] - sx) / self.width)) - 1, int(np.ceil((hi[0] - sx) / self.width)) + 1)
        ky = (int(np.floor((lo[1] - sy) / self.height)) - 1, int(np.ceil((hi[1] - sy) / self.height)) + 1)
        # Copy (i, j) of star k is at image pixel (x + sx + i W, y + sy + j H) (`Sky.frame`: image u shows field
        # u - s), in the crop at `scale` times that plus the offset.
        _splat(out, self.x + sx, self.y + sy, self.flux, scale, float(offset[0]), float(offset[1]), self.width,
               self.height, *kx, *ky, False)
        return cv2.GaussianBlur(out, (0, 0), STAR_BLUR * scale)


@numba.njit(cache=True, nogil=True)
def _splat(image: np.ndarray, x: np.ndarray, y: np.ndarray, flux: np.ndarray, scale: float, ox: float, oy: float,
           period_x: int, period_y: int, i0: int, i1: int, j0: int, j1: int, wrap: bool) -> None:
    """Add point fluxes to `image (h, w)` with bilinear weights, in place: the copies `(i, j)` in
    `[i0, i1) x [j0, j1)` of the points `(x, y) (N,)` of a field `period_x x period_y` pixels, each at
    `scale (x + i period_x) + ox` (likewise in y) with flux `flux * scale^2`; copies that land outside
    `(-2, w + 1) x (-2, h + 1)` are skipped, and what falls outside the image wraps round (`wrap`) or is dropped.
    The sums run in numpy's `add.at` order (copies, then the four corners, then the points). A compiled loop
    (numba): numpy's `add.at` per copy and corner, with the arrays each one needs, was most of a crop's star cost."""
    h, w = image.shape
    gain = scale**2
    for i in range(i0, i1):
        for j in range(j0, j1):
            for corner in range(4):
                dx, dy = corner % 2, corner // 2
                for k in range(x.shape[0]):
                    u, v = scale * (x[k] + i * period_x) + ox, scale * (y[k] + j * period_y) + oy
                    if not (-2 < u < w + 1 and -2 < v < h + 1):
                        continue
                    cu, cv = np.floor(u), np.floor(v)
                    fx, fy = u - cu, v - cv
                    col, row = int(cu) + dx, int(cv) + dy
                    if wrap:
                        col, row = col % w, row % h
                    elif not (0 <= col < w and 0 <= row < h):
                        continue
                    wx, wy = fx if dx else 1 - fx, fy if dy else 1 - fy
                    image[row, col] += np.float32(flux[k] * gain * (wx * wy))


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
    clouds = _fractal_noise(rng, cw, ch)
    land = _fractal_noise(rng, cw, ch)
    canvas = np.empty((ch, cw, 4), np.float32)
    _limb(clouds, land, float(centre[0]), float(centre[1]), float(radius), OCEAN, LAND, HAZE, rng.uniform(0.55, 1.0),
          canvas)
    return canvas, origin


@numba.njit(cache=True, nogil=True)
def _limb(clouds: np.ndarray, land: np.ndarray, cx: float, cy: float, radius: float, ocean: np.ndarray,
          ground: np.ndarray, haze: np.ndarray, gain: float, out: np.ndarray) -> None:
    """The Earth disk of `radius` canvas pixels around `(cx, cy)` into `out (h, w, 4)` (BGR + alpha), with the
    noise fields `clouds`, `land (h, w)` in about [0, 1] and the colours `ocean`, `ground`, `haze (3,)`. One
    compiled pass (numba) in place of about twenty numpy passes over the canvas, each with its temporary."""
    for y in range(out.shape[0]):
        for x in range(out.shape[1]):
            r = np.hypot(x - cx, y - cy)
            depth = min(max((radius - r) / (0.04 * radius), 0.0), 1.0)  # 0 at the limb, 1 well inside the disk
            cloud = min(max((clouds[y, x] - 0.42) * 4.0, 0.0), 1.0)
            dry = min(max((land[y, x] - 0.55) * 4.0, 0.0), 1.0)
            # Limb: the surface darkens and hazes into blue towards the edge; a thin glow extends beyond it.
            mu = np.sqrt(depth)
            glow = np.exp(-max(r - radius, 0.0) / (0.0015 * radius)) if r >= radius else 0.0
            alpha = min(max(radius - r + 0.5, 0.0), 1.0)  # anti-aliased disk edge
            for c in range(3):
                surface = (ocean[c] * (1 - dry) + ground[c] * dry) * (1 - cloud) + CLOUD * cloud
                surface = surface * (0.5 + 0.5 * mu) + (haze[c] * (1 - mu) * 0.6 if r < radius else 0.0)
                out[y, x, c] = (surface * alpha + haze[c] * glow * 0.8) * gain
            out[y, x, 3] = max(alpha, glow * 0.8)
