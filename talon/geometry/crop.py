"""The crop: an affine map (uniform scale + offset) from original pixels to `S x S` crop pixels.

Both sides use OpenCV's pixel convention (pixel centres at integers). A square box whose edges are
`[x0, x0 + side] x [y0, y0 + side]` in edge coordinates (`u + 0.5`) maps to crop edges `[0, S] x [0, S]`:
`u_c = s u + s (0.5 - x0) - 0.5` with `s = S / side`. The crop intrinsics are `K_crop = A K`; PnP runs in the
original image with the original `K` and distortion, after mapping predictions back through `inverse`.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from talon.geometry.camera import Camera, project
from talon.geometry.rotations import quat_to_matrix

MIN_SIDE_PX = 8.0


@dataclass(frozen=True)
class CropTransform:
    """`u_c = scale * u + offset` for original pixels `u`, crop size `size x size`."""

    scale: float
    offset: tuple[float, float]
    size: int

    @property
    def matrix(self) -> np.ndarray:
        """The 3x3 affine `A` (original -> crop pixels)."""
        s, (ox, oy) = self.scale, self.offset
        return np.array([[s, 0.0, ox], [0.0, s, oy], [0.0, 0.0, 1.0]])

    def forward(self, uv: np.ndarray) -> np.ndarray:
        """Original pixels `(..., 2)` -> crop pixels."""
        return np.asarray(uv, np.float64) * self.scale + np.asarray(self.offset)

    def inverse(self, uv_crop: np.ndarray) -> np.ndarray:
        """Crop pixels `(..., 2)` -> original pixels."""
        return (np.asarray(uv_crop, np.float64) - np.asarray(self.offset)) / self.scale

    def crop_intrinsics(self, K: np.ndarray) -> np.ndarray:
        """`K_crop = A @ K`."""
        return self.matrix @ np.asarray(K, np.float64)

    def warp(self, image: np.ndarray, fill: float | tuple[float, ...] = 0) -> np.ndarray:
        """Resample `image (H, W[, C])` into the `size x size` crop (bilinear; `fill` outside the frame, black by
        default, per channel if a tuple)."""
        s = self.scale
        if s < 0.5:
            # warpAffine has no area filter: shrink with cv2.resize(INTER_AREA) first so downscaling does not
            # alias. Only the crop's source window is shrunk (padded so the filters at its edges see real
            # neighbours): a small target in a large frame costs its own area, not the frame's. An explicit size
            # makes the resize's scale exactly `small / window` on each axis.
            h, w = image.shape[:2]
            pad = int(np.ceil(1.0 / s)) + 2
            (x0, y0), (x1, y1) = self.inverse(np.array([[-0.5, -0.5], [self.size - 0.5, self.size - 0.5]]))
            xa, ya = max(0, int(np.floor(x0)) - pad), max(0, int(np.floor(y0)) - pad)
            xb, yb = min(w, int(np.ceil(x1)) + pad), min(h, int(np.ceil(y1)) + pad)
            if xb <= xa or yb <= ya:  # the crop lies wholly outside the frame
                return np.full((self.size, self.size, *image.shape[2:]), fill, image.dtype)
            window = image[ya:yb, xa:xb]
            small_w, small_h = max(1, round((xb - xa) * 2 * s)), max(1, round((yb - ya) * 2 * s))
            small = cv2.resize(window, (small_w, small_h), interpolation=cv2.INTER_AREA)
            sx, sy = small_w / (xb - xa), small_h / (yb - ya)
            pre = np.array([[sx, 0.0, sx * (0.5 - xa) - 0.5], [0.0, sy, sy * (0.5 - ya) - 0.5], [0.0, 0.0, 1.0]])
            A = self.matrix @ np.linalg.inv(pre)
            return cv2.warpAffine(small, A[:2], (self.size, self.size), flags=cv2.INTER_LINEAR,
                                  borderMode=cv2.BORDER_CONSTANT, borderValue=fill)
        return cv2.warpAffine(image, self.matrix[:2], (self.size, self.size), flags=cv2.INTER_LINEAR,
                              borderMode=cv2.BORDER_CONSTANT, borderValue=fill)

    def to_array(self) -> np.ndarray:
        """`(scale, offset_x, offset_y)` for storage beside the pixels."""
        return np.array([self.scale, *self.offset])

    @classmethod
    def from_array(cls, a: np.ndarray, size: int) -> CropTransform:
        return cls(scale=float(a[0]), offset=(float(a[1]), float(a[2])), size=int(size))


def square_crop(center: np.ndarray, side: float, size: int) -> CropTransform:
    """The crop whose square box of `side` original pixels is centred on pixel `center (2,)`."""
    side = max(float(side), MIN_SIDE_PX)
    s = size / side
    x0 = center[0] + 0.5 - side / 2.0  # left edge, edge coordinates
    y0 = center[1] + 0.5 - side / 2.0
    return CropTransform(scale=s, offset=(s * (0.5 - x0) - 0.5, s * (0.5 - y0) - 0.5), size=size)


def crop_from_bbox(bbox: np.ndarray, size: int, margin: float = 0.15) -> CropTransform:
    """Square crop around `bbox = (x0, y0, x1, y1)` (pixels), side = longer side * (1 + 2 margin)."""
    x0, y0, x1, y1 = np.asarray(bbox, np.float64)
    center = np.array([(x0 + x1) / 2.0, (y0 + y1) / 2.0])
    return square_crop(center, max(x1 - x0, y1 - y0) * (1.0 + 2.0 * margin), size)


def full_frame_crop(width: int, height: int, size: int) -> CropTransform:
    """The whole image letterboxed into the square (the paper's no-crop ablation)."""
    return square_crop(np.array([(width - 1) / 2.0, (height - 1) / 2.0]), max(width, height), size)


def bbox_from_points(uv: np.ndarray, width: int, height: int, mask: np.ndarray | None = None) -> np.ndarray:
    """Tight box `(x0, y0, x1, y1)` of the (masked) points `(N, 2)`, clipped to the image."""
    pts = np.asarray(uv, np.float64)
    if mask is not None and np.any(mask):
        pts = pts[np.asarray(mask, bool)]
    x0, y0 = np.clip(pts.min(axis=0), [0, 0], [width - 1, height - 1])
    x1, y1 = np.clip(pts.max(axis=0), [0, 0], [width - 1, height - 1])
    return np.array([x0, y0, x1, y1])


def reprojected_box(keypoints_3d: np.ndarray, q: np.ndarray, t: np.ndarray, camera: Camera) -> np.ndarray:
    """The box `(x0, y0, x1, y1)` of the keypoint model `(K, 3)` seen with pose `q` (xyzw), `t`: the tracking
    box of the next frames (`bbox_from_points`, clipped to the image)."""
    uv = project(keypoints_3d, quat_to_matrix(np.asarray(q)), np.asarray(t), camera)
    return bbox_from_points(uv, camera.width, camera.height)


def extrapolate_boxes(frames: list[int], boxes: np.ndarray, targets: list[int]) -> np.ndarray:
    """Boxes at frames `targets`: centre and log-size of `boxes (n, 4)` at `frames` fitted linearly in time."""
    centre = (boxes[:, :2] + boxes[:, 2:]) / 2.0  # (n, 2)
    log_size = np.log(np.maximum(boxes[:, 2:] - boxes[:, :2], 1.0))  # (n, 2)
    values = np.concatenate([centre, log_size], axis=1)  # (n, 4)
    if len(set(frames)) > 1:
        slope, intercept = np.polyfit(np.asarray(frames, np.float64), values, 1)  # (4,), (4,)
    else:
        slope, intercept = np.zeros(4), values[0]
    at = np.asarray(targets, np.float64)[:, None] * slope + intercept  # (m, 4)
    half = np.exp(at[:, 2:]) / 2.0
    return np.concatenate([at[:, :2] - half, at[:, :2] + half], axis=1)


def crops_around(uv: np.ndarray, width: int, height: int, size: int, margin: float) -> list[CropTransform]:
    """One crop per frame around its points `uv (n, K, 2)` (original pixels): the training box definition
    (`bbox_from_points`, clipped to the `width x height` image) widened by `margin`."""
    return [crop_from_bbox(bbox_from_points(p, width, height), size, margin) for p in np.asarray(uv)]


def jitter_bbox(bbox: np.ndarray, rng: np.random.Generator, scale: float = 0.1, shift: float = 0.05) -> np.ndarray:
    """Training augmentation: scale the box by `1 + U(-scale, scale)` and shift its centre by
    `U(-shift, shift)` of its size on each axis, drawn from the seeded `rng`."""
    x0, y0, x1, y1 = np.asarray(bbox, np.float64)
    w, h = x1 - x0, y1 - y0
    cx = (x0 + x1) / 2 + rng.uniform(-shift, shift) * w
    cy = (y0 + y1) / 2 + rng.uniform(-shift, shift) * h
    f = 1.0 + rng.uniform(-scale, scale)
    return np.array([cx - f * w / 2, cy - f * h / 2, cx + f * w / 2, cy + f * h / 2])


def turn_matrix(angle: float, size: int) -> np.ndarray:
    """The `2 x 3` affine that turns `size x size` crop pixels by `angle` radians about the crop centre
    `c = ((S - 1) / 2, (S - 1) / 2)`: `u' = R (u - c) + c`, `R = [[cos, -sin], [sin, cos]]` in pixel axes (x
    right, y down), so a positive angle turns the picture clockwise on screen: what rolling the camera about
    its optical axis does to the picture, up to the crop centre's offset from the principal point."""
    cos, sin = np.cos(angle), np.sin(angle)
    rotation = np.array([[cos, -sin], [sin, cos]])
    centre = np.full(2, (size - 1) / 2.0)
    return np.concatenate([rotation, (centre - rotation @ centre)[:, None]], axis=1)


def turn(uv_crop: np.ndarray, angle: float, size: int) -> np.ndarray:
    """Crop pixels `(..., 2)` turned by `angle` about the crop centre (`turn_matrix`)."""
    m = turn_matrix(angle, size)
    return np.asarray(uv_crop, np.float64) @ m[:, :2].T + m[:, 2]


def normalize(uv_crop: np.ndarray, size: int) -> np.ndarray:
    """Crop pixels -> DSNT coordinates in [-1, 1]: `c = (2u + 1) / S - 1`."""
    return (2.0 * np.asarray(uv_crop) + 1.0) / size - 1.0


def denormalize(c: np.ndarray, size: int) -> np.ndarray:
    """DSNT coordinates -> crop pixels: `u = ((c + 1) S - 1) / 2`."""
    return ((np.asarray(c) + 1.0) * size - 1.0) / 2.0
