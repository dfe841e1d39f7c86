"""Render the spacecraft seen with pose `(R, t)` (body -> camera): back-face culling, a z-buffer over the
box of the image it covers, a shadow map from the sun, per-pixel shading, and keypoint visibility decided
against the rendered depth.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from talon.data.dense import encode_dense
from talon.data.synthetic.materials import CrinkleTexture
from talon.data.synthetic.raster import rasterize, rasterize_map
from talon.data.synthetic.shading import Lighting, ShadowTable, shade, shadowed_points
from talon.data.synthetic.spacecraft import Spacecraft
from talon.geometry.camera import Camera, in_image, project_camera_points, transform

NEAR = 0.05  # metres: faces with a vertex closer than this are not drawn
SHADOW_TEXELS = 256  # across the shadow map of a frame at the camera's resolution


@dataclass(frozen=True)
class Layer:
    """The spacecraft within the image box `[x0, x0 + w) x [y0, y0 + h)`: `mask (h, w)`, `inv_depth (h, w)`
    (`1/z`, -inf on background), `face (h, w)` (-1 on background), `radiance (h, w, 3)` BGR (0 outside) and
    `normals (h, w, 3)`, the camera-frame unit normal of the surface seen (facing the camera; 0 outside)."""

    x0: int
    y0: int
    mask: np.ndarray
    inv_depth: np.ndarray
    face: np.ndarray
    radiance: np.ndarray
    normals: np.ndarray

    def full_mask(self, width: int, height: int) -> np.ndarray:
        """The spacecraft mask `(height, width)` of the whole image."""
        out = np.zeros((height, width), bool)
        h, w = self.mask.shape
        out[self.y0:self.y0 + h, self.x0:self.x0 + w] = self.mask
        return out

    def camera_points(self, K: np.ndarray) -> np.ndarray:
        """The camera-frame point `(h, w, 3)` each pixel of the box sees (0 outside the mask), from its depth:
        `p = z ((u - cx) / fx, (v - cy) / fy, 1)`, `u = x0 + column`, as `render` keys the z-buffer. A pixel
        whose centre lies just past the edge of the face it shows (the rasteriser fills those too) gets that
        face's plane extrapolated, which is far from the face when it is seen nearly edge-on."""
        h, w = self.mask.shape
        rows, cols = np.mgrid[0:h, 0:w].astype(np.float32)
        rays = np.stack([(self.x0 + cols - K[0, 2]) / K[0, 0], (self.y0 + rows - K[1, 2]) / K[1, 1],
                         np.ones_like(rows)], axis=-1)  # (h, w, 3)
        depth = np.divide(1.0, self.inv_depth, out=np.zeros_like(self.inv_depth), where=self.mask)
        return (rays * depth[..., None]).astype(np.float32)

    def dense_labels(self, width: int, height: int, vectors: np.ndarray | None = None) -> np.ndarray:
        """The whole image's dense labels `(height, width, 4) uint8` (`talon.data.dense`): the box's
        `vectors (h, w, 3)`, its surface normals by default."""
        full = np.zeros((height, width, 3), np.float32)
        h, w = self.mask.shape
        full[self.y0:self.y0 + h, self.x0:self.x0 + w] = self.normals if vectors is None else vectors
        return encode_dense(full, self.full_mask(width, height).astype(np.float32))


def dense_labels(layer: Layer, kind: str, craft: Spacecraft, R: np.ndarray, t: np.ndarray, camera: Camera
                 ) -> np.ndarray:
    """The dense labels `(H, W, 4) uint8` of `camera`'s image of `craft` rendered as `layer` with pose `(R, t)`,
    of `kind` (`talon.config.schema.DENSE_KINDS`)."""
    return DENSE_VECTORS[kind](layer, craft, R, t, camera)


def _object_offsets(layer: Layer, craft: Spacecraft, R: np.ndarray, t: np.ndarray, camera: Camera) -> np.ndarray:
    """`coords` labels: each pixel's `R (p - c) / s` in `craft.coord_frame` (`talon.data.dense`), its point `p`
    clamped into the bounding box of the face it shows (`Layer.camera_points`: past a face's edge its plane
    runs on; 1-8 % of a crop's pixels lay more than 2 cm outside that box, 0.2-0.8 % more than 10 cm)."""
    centre, scale = craft.coord_frame
    corners = craft.mesh.vertices[craft.mesh.faces]  # (F, P, 3), padding repeats a vertex
    seen = np.where(layer.mask, layer.face, 0)  # (h, w): the face each pixel shows (0 outside: masked anyway)
    points = (layer.camera_points(camera.K) - t) @ R  # (h, w, 3) body frame: R^T (p_c - t)
    points = np.clip(points, corners.min(1)[seen], corners.max(1)[seen])
    return layer.dense_labels(camera.width, camera.height, (points - centre) @ R.T / scale)


def _surface_normals(layer: Layer, craft: Spacecraft, R: np.ndarray, t: np.ndarray, camera: Camera) -> np.ndarray:
    """`normals` labels: the layer's own camera-frame surface normals."""
    return layer.dense_labels(camera.width, camera.height)


DENSE_VECTORS = {"normals": _surface_normals, "coords": _object_offsets}  # keyed by DENSE_KINDS


class ShadowMap:
    """Orthographic depth map of the spacecraft seen from the sun, in the body frame, `texels` across; `table`
    is what the shading loop reads."""

    def __init__(self, craft: Spacecraft, sun_body: np.ndarray, texels: int = SHADOW_TEXELS) -> None:
        mesh = craft.mesh
        sun = sun_body / np.linalg.norm(sun_body)
        e1 = _cross(sun, np.array([1.0, 0.0, 0.0] if abs(sun[0]) < 0.9 else [0.0, 1.0, 0.0]))
        e1 = e1 / np.linalg.norm(e1)
        e2 = _cross(sun, e1)
        radius = float(np.sqrt(np.einsum("vi,vi->v", mesh.vertices, mesh.vertices).max())) * 1.02
        texel = 2 * radius / texels
        axes = np.stack([e1, e2, sun])  # (3, 3) rows: the map's two axes, the direction of its height
        nl = mesh.normals @ sun
        faces = np.flatnonzero((nl > 1e-3) | (mesh.two_sided & (np.abs(nl) > 1e-3)))
        xy = (mesh.vertices @ axes[:2].T + radius) / texel  # (V, 2) texels
        # Height towards the sun on the plane n.p = d: h = (d - (n.e1) x - (n.e2) y) / (n.L), with x = texel u - r.
        n12, nL = mesh.normals[faces] @ axes[:2].T, nl[faces]  # (F', 2), (F',)
        c = (mesh.offsets[faces] + n12.sum(1) * radius) / nL
        planes = np.concatenate([-n12 * (texel / nL)[:, None], c[:, None]], axis=1)
        height, _ = rasterize_map(xy[mesh.faces[faces]], planes, texels, texels)
        self.table = ShadowTable(height=height, axes=axes, radius=radius, texel=texel)

    def __call__(self, points_body: np.ndarray, cos_sun: np.ndarray) -> np.ndarray:
        """Whether body points `(N, 3)` lie in shadow; `cos_sun (N,)` is `n . L` of their surface."""
        m = self.table
        return shadowed_points(m.height, m.axes, m.radius, m.texel, np.ascontiguousarray(points_body, np.float64),
                               np.asarray(cos_sun, np.float64))


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """`a x b` of two `(3,)` vectors (`np.cross` costs more than the rest of a shadow map's set-up)."""
    return np.array([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]])


def render(craft: Spacecraft, crinkle: CrinkleTexture, R: np.ndarray, t: np.ndarray, camera: Camera,
           lighting: Lighting, shadows: bool = True, shadow_texels: int = SHADOW_TEXELS) -> Layer:
    """Rasterise and shade the spacecraft for pose `R (3, 3)`, `t (3,)` into the image box it covers, with a
    shadow map `shadow_texels` across."""
    mesh = craft.mesh
    verts = transform(mesh.vertices, R, t)  # (V, 3) camera frame
    normals = mesh.normals @ R.T  # (F, 3)
    offsets = mesh.offsets + normals @ t  # planes n.p = d in the camera frame
    # Front faces have the camera (the origin) on their outer side: n.(0 - p) > 0, i.e. d < 0. Two-sided faces
    # seen from behind are turned round so that shading and the key below see the side facing the camera.
    flip = mesh.two_sided & (offsets > 0)
    normals[flip] *= -1
    offsets[flip] *= -1
    keep = (offsets < 0) & np.all(verts[mesh.faces][..., 2] > NEAR, axis=1)
    faces = np.flatnonzero(keep)
    uv = project_camera_points(_clamp_depth(verts), camera)  # (V, 2); the clamp only touches culled faces
    if faces.size == 0:
        return _empty_layer()
    pts = uv[mesh.faces[faces]]  # (F', P, 2)
    lo = np.floor(pts.reshape(-1, 2).min(0)).astype(int) - 1
    hi = np.ceil(pts.reshape(-1, 2).max(0)).astype(int) + 2
    x0, y0 = max(lo[0], 0), max(lo[1], 0)
    x1, y1 = min(hi[0], camera.width), min(hi[1], camera.height)
    if x1 <= x0 or y1 <= y0:
        return _empty_layer()
    K = camera.K
    n, d = normals[faces], offsets[faces]
    # 1/z = n.r / d on the ray r = ((u - cx) / fx, (v - cy) / fy, 1), u = x0 + box column: linear in (column, row).
    a, b = n[:, 0] / (K[0, 0] * d), n[:, 1] / (K[1, 1] * d)
    c = (n[:, 2] + n[:, 0] * (x0 - K[0, 2]) / K[0, 0] + n[:, 1] * (y0 - K[1, 2]) / K[1, 1]) / d
    key, local = rasterize(pts - [x0, y0], np.stack([a, b, c], axis=1), y1 - y0, x1 - x0)
    mask = local >= 0
    face = np.take(np.append(faces, -1).astype(np.int32), local)  # local -1 (background) picks the appended -1
    if mask.any():
        shadow = ShadowMap(craft, R.T @ lighting.sun, shadow_texels).table \
            if shadows and lighting.intensity > 0 else None
        radiance = shade(face, key, x0, y0, normals, R, t, mesh, camera, lighting, crinkle, shadow)
    else:
        radiance = np.zeros((*mask.shape, 3), np.float32)
    seen = np.take(np.concatenate([normals, np.zeros((1, 3))]).astype(np.float32), face, axis=0)  # -1: the 0 row
    return Layer(x0=x0, y0=y0, mask=mask, inv_depth=key, face=face, radiance=radiance, normals=seen)


def _clamp_depth(p: np.ndarray) -> np.ndarray:
    """Points `(N, 3)` with `z` raised to `NEAR`, so projecting points behind the camera cannot divide by 0."""
    return np.concatenate([p[:, :2], np.maximum(p[:, 2:], NEAR)], axis=1)


def _empty_layer() -> Layer:
    return Layer(x0=0, y0=0, mask=np.zeros((0, 0), bool), inv_depth=np.zeros((0, 0), np.float32),
                 face=np.zeros((0, 0), np.int32), radiance=np.zeros((0, 0, 3), np.float32),
                 normals=np.zeros((0, 0, 3), np.float32))


def keypoint_visibility(layer: Layer, keypoints: np.ndarray, R: np.ndarray, t: np.ndarray, camera: Camera,
                        tolerance: float) -> np.ndarray:
    """`(K,)` bool: inside the image, in front of the camera, and not behind a rendered face by more than
    `tolerance` metres. The farthest surface in the 3 x 3 pixels around the projection is used, so a landmark
    on a silhouette edge is not hidden by the rounding of its pixel."""
    p = transform(keypoints, R, t)
    uv = project_camera_points(_clamp_depth(p), camera)
    visible = in_image(uv, camera) & (p[:, 2] > NEAR)
    h, w = layer.mask.shape
    seen = np.flatnonzero(visible)
    cu, cv = (np.rint(uv[seen]) - [layer.x0, layer.y0]).astype(int).T  # each keypoint's pixel in the box
    # Where part of the neighbourhood lies outside the spacecraft's box it is background: nothing occludes.
    inner = (cu >= 1) & (cu <= w - 2) & (cv >= 1) & (cv <= h - 2)
    near, cu, cv = seen[inner], cu[inner], cv[inner]
    offsets = np.arange(-1, 2)  # the 3 x 3 neighbourhood; its smallest 1/z is the farthest surface
    w_far = layer.inv_depth[cv[:, None, None] + offsets[:, None], cu[:, None, None] + offsets].min(axis=(1, 2))
    with np.errstate(divide="ignore"):  # w_far -inf (background): the first test decides
        visible[near] = (w_far <= 0) | (1.0 / w_far >= p[near, 2] - tolerance)
    return visible
