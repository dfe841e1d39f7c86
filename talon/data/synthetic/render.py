"""Render the spacecraft seen with pose `(R, t)` (body -> camera): back-face culling, a z-buffer over the
box of the image it covers, a shadow map from the sun, per-pixel shading, and keypoint visibility decided
against the rendered depth.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from talon.data.dense import encode_dense
from talon.data.synthetic.materials import CrinkleTexture
from talon.data.synthetic.raster import rasterize
from talon.data.synthetic.shading import Lighting, shade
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

    def dense_labels(self, width: int, height: int) -> np.ndarray:
        """The whole image's dense labels `(height, width, 4) uint8` (`talon.data.dense`)."""
        normals = np.zeros((height, width, 3), np.float32)
        h, w = self.mask.shape
        normals[self.y0:self.y0 + h, self.x0:self.x0 + w] = self.normals
        return encode_dense(normals, self.full_mask(width, height).astype(np.float32))


class ShadowMap:
    """Orthographic depth map of the spacecraft seen from the sun, in the body frame, `texels` across."""

    def __init__(self, craft: Spacecraft, sun_body: np.ndarray, texels: int = SHADOW_TEXELS) -> None:
        mesh = craft.mesh
        self.sun = sun_body / np.linalg.norm(sun_body)
        e1 = np.cross(self.sun, [1.0, 0.0, 0.0] if abs(self.sun[0]) < 0.9 else [0.0, 1.0, 0.0])
        self.e1 = e1 / np.linalg.norm(e1)
        self.e2 = np.cross(self.sun, self.e1)
        self.radius = float(np.linalg.norm(mesh.vertices, axis=1).max()) * 1.02
        self.texels = texels
        self.texel = 2 * self.radius / texels
        nl = mesh.normals @ self.sun
        faces = np.flatnonzero((nl > 1e-3) | (mesh.two_sided & (np.abs(nl) > 1e-3)))
        xy = (mesh.vertices @ np.stack([self.e1, self.e2], axis=1) + self.radius) / self.texel  # (V, 2) texels
        # Height towards the sun on the plane n.p = d: h = (d - (n.e1) x - (n.e2) y) / (n.L), with x = texel u - r.
        n1, n2, nL = mesh.normals[faces] @ self.e1, mesh.normals[faces] @ self.e2, nl[faces]
        c = (mesh.offsets[faces] + (n1 + n2) * self.radius) / nL
        planes = np.stack([-n1 * self.texel / nL, -n2 * self.texel / nL, c], axis=1)
        self.height, _ = rasterize(xy[mesh.faces[faces]], planes, texels, texels)

    def __call__(self, points_body: np.ndarray, cos_sun: np.ndarray) -> np.ndarray:
        """Whether body points `(N, 3)` lie in shadow; `cos_sun (N,)` is `n . L` of their surface."""
        ij = np.clip(((points_body @ np.stack([self.e1, self.e2], axis=1) + self.radius) / self.texel).astype(int),
                     0, self.texels - 1)
        occluder = self.height[ij[:, 1], ij[:, 0]]
        # Bias against self-shadowing "acne": the map's height error grows with the slope tan(angle to the sun).
        slope = np.sqrt(np.clip(1.0 - cos_sun**2, 0.0, 1.0)) / np.maximum(cos_sun, 0.1)
        return occluder > points_body @ self.sun + self.texel * (1.5 + slope)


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
    face = np.where(mask, faces[np.maximum(local, 0)], -1)
    radiance = np.zeros((*mask.shape, 3), np.float32)
    rows, cols = np.nonzero(mask)
    if rows.size:
        shadow = ShadowMap(craft, R.T @ lighting.sun, shadow_texels) if shadows and lighting.intensity > 0 else None
        radiance[rows, cols] = shade(face[rows, cols], cols + float(x0), rows + float(y0), key[rows, cols], normals,
                                     R, t, mesh, camera, lighting, crinkle, shadow)
    seen = np.zeros((*mask.shape, 3), np.float32)
    seen[rows, cols] = normals[face[rows, cols]]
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
    for k in np.flatnonzero(visible):
        cu, cv = int(round(uv[k, 0])) - layer.x0, int(round(uv[k, 1])) - layer.y0
        if not (1 <= cu <= w - 2 and 1 <= cv <= h - 2):
            continue  # part of the neighbourhood lies outside the spacecraft's box: background, nothing occludes
        w_far = layer.inv_depth[cv - 1:cv + 2, cu - 1:cu + 2].min()  # smallest 1/z: the farthest surface
        visible[k] = w_far <= 0 or 1.0 / w_far >= p[k, 2] - tolerance
    return visible
