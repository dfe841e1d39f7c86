"""A synthetic sequence's frames rendered directly as training crops: a crop is a camera of its own.

A crop (`talon.geometry.crop.CropTransform`) maps camera pixels to crop pixels by a scale `s` and an offset, so
it is the pinhole camera `K_crop = A K` of `S x S` pixels (DESIGN section 3). The rasteriser, the shading and
the keypoint visibility run in that camera as they run in the full one, and only the crop's `S x S` pixels are
drawn. The crop is placed as `talon shard` places it (`talon.data.shards.CROPS`: the keypoints' box, clipped to
the image and widened by the margin, or the letterboxed frame), around the labels a dataset reader derives
(`talon.data.formats.base.frame_labels`); the renderer knows the pose, so it knows the box before it draws.

Everything else is `SequenceRenderer`'s: the craft, the trajectory, the lighting, the hard frames, the exposure
and every random draw, from the same streams, so frame `i` of sequence `index` is the frame `talon synth` writes
for that config, seen through the crop. What a crop renders at its own resolution, not the camera's:
- the stars (points of the frame) are splatted straight into each crop, with the flux a crop pixel averages
  and their blur in crop pixels (`Stars.through`);
- the Earth canvas is the frame at scale `c`, the largest crop scale of the frames asked for, at most
  `EARTH_MAX_SCALE`: the same Earth, resampled into each crop (bilinear). The cap bounds its per-sequence cost,
  which grows with the canvas' area; the Earth is smooth, and only its limb is softer in close crops;
- the shadow map has about one texel per crop pixel across the craft (`shadow_texels`);
- glare is drawn on a blank canvas of the Earth canvas' size and resampled likewise (its streaks are wider in
  proportion);
- the sensor noise's sigma is scaled by the finest crop scale `s` (at most 1), as averaging `1 / s^2` camera
  pixels into one crop pixel does;
- the lens' blur (`PSF_SIGMA` camera pixels, `PSF_SIGMA * s` crop pixels) is widened by `AA_SIGMA` crop pixels,
  which stand in for the area filter a shard's crop is resampled with (edges and sub-pixel parts blend);
- crop pixels outside the camera's image are black, as the shard's warp leaves them;
- there is no JPEG round trip.

`dense(frame)` gives the crop's dense labels (`talon.data.dense`) from the frame's own layer, drawn in the crop
camera at crop resolution: the coverage of a crop pixel is 0 or 1 where the shard's area filter averages it.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from talon.data.dense import BACKGROUND
from talon.data.formats.base import Frame as LabelledFrame
from talon.data.formats.base import frame_labels
from talon.data.shards import CROPS, ShardSpec
from talon.data.synthetic.backgrounds import blend, earth_affine
from talon.data.synthetic.config import SynthConfig
from talon.data.synthetic.effects import GLARE, SensorNoise, add_glare
from talon.data.synthetic.render import SHADOW_TEXELS, dense_labels, keypoint_visibility, render
from talon.data.synthetic.sequence import FRAME, PSF_SIGMA, Frame, SequenceRenderer, stream
from talon.geometry.camera import Camera
from talon.geometry.crop import CropTransform
from talon.geometry.rotations import matrix_to_quat

AA_SIGMA = 0.5  # crop pixels: the resampling filter of a shard's crop, as a Gaussian (see the module docstring)
EARTH_MAX_SCALE = 0.25  # the Earth canvas' largest scale (see the module docstring)
MIN_SHADOW_TEXELS = 64
WARP = cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP


@dataclass(frozen=True)
class CropLabels:
    """A frame's labels before rendering: keypoints `uv (K, 2)` in camera pixels, `in_image (K,)` (in the image
    and in front of the camera; occlusion is decided once rendered), the crop placed around them and the pose's
    quaternion `q (4,)` (xyzw, w >= 0)."""

    uv: np.ndarray
    in_image: np.ndarray
    crop: CropTransform
    q: np.ndarray

    @property
    def keypoints(self) -> np.ndarray:
        """The keypoints `(K, 2)` in crop pixels."""
        return self.crop.forward(self.uv)


class CropRenderer(SequenceRenderer):
    """Sequence `index` of `cfg`, frames `frames` only, each rendered as its `size x size` crop (`crop`: a
    `talon.data.shards.CROPS` name, `margin` its margin). `frame(i)` returns the crop as `Frame.image`
    `(S, S, 3) uint8` BGR, with the visibility of the keypoints in it; `labels[i]` holds its crop."""

    def __init__(self, cfg: SynthConfig, index: int, frames: Iterable[int], size: int, crop: str = "bbox",
                 margin: float = 0.15) -> None:
        self.frames = sorted({int(f) for f in frames})
        bad = [f for f in self.frames if not 0 <= f < cfg.frames]
        if bad:
            raise ValueError(f"frames {bad}: outside the sequence's {cfg.frames} frames")
        self.spec = ShardSpec(size=size, crop=crop, margin=margin)
        self.labels: dict[int, CropLabels] = {}
        super().__init__(cfg, index)  # calls `earth_scale`, then `sensor_noise`

    def earth_scale(self) -> float:
        """Places every asked-for frame's crop (the trajectory is drawn by now); the canvas takes the finest."""
        points = self.craft.keypoints
        quats = matrix_to_quat(self.trajectory.R[self.frames])  # (n, 4): one call, scipy's cost is per call
        for i, q in zip(self.frames, quats, strict=True):
            R, t = self.trajectory.R[i], self.trajectory.t[i]
            uv, in_image, bbox = frame_labels(points, R, t, self.camera, np.ones(len(points), bool))
            labelled = LabelledFrame(image=Path(), index=i, q=q, t=t, keypoints_2d=uv, visibility=in_image,
                                     bbox=bbox)
            self.labels[i] = CropLabels(uv=uv, in_image=in_image, q=q,
                                        crop=CROPS[self.spec.crop](labelled, self.camera, self.spec))
        self.finest = max(label.crop.scale for label in self.labels.values())
        return min(EARTH_MAX_SCALE, self.finest)

    def sensor_noise(self, rng: np.random.Generator) -> SensorNoise:
        cfg, s = self.cfg, min(1.0, self.finest)
        return SensorNoise(rng, self.spec.size, self.spec.size, cfg.read_noise * s, cfg.shot_noise * s)

    def _to_canvas(self, crop: CropTransform) -> np.ndarray:
        """The `2 x 3` affine from crop pixels to canvas pixels (`cv2.WARP_INVERSE_MAP`'s direction): camera
        pixel `u = (u_c - offset) / s`, canvas pixel `c (u + 0.5) - 0.5` (pixel edges scale, centres follow)."""
        w, h = self.canvas_size
        cx, cy = w / self.cfg.width, h / self.cfg.height
        (ox, oy), s = crop.offset, crop.scale
        return np.array([[cx / s, 0.0, cx * (0.5 - ox / s) - 0.5], [0.0, cy / s, cy * (0.5 - oy / s) - 0.5]])

    def frame(self, i: int) -> Frame:
        if i not in self.labels:
            raise ValueError(f"frame {i}: not one of the frames this renderer placed crops for ({self.frames})")
        cfg, traj, kind, label = self.cfg, self.trajectory, self.hard[i], self.labels[i]
        S, crop = self.spec.size, label.crop
        camera = self._crop_camera(crop)
        rng = stream(cfg, self.index, FRAME, i)
        R, t = traj.R[i], traj.t[i]
        layer = render(self.craft, self.crinkle, R, t, camera, self.lighting(i),
                       shadow_texels=shadow_texels(self.craft.diameter * camera.K[0, 0] / t[2]))
        (w, h), to_canvas = self.canvas_size, self._to_canvas(crop)
        stars = self.stars.through(traj.sky_shift[i], crop.scale, crop.offset, S)
        earth = None
        if self.earth is not None:
            # (2, 3) @ (3, 3): crop pixels -> canvas pixels -> Earth-canvas pixels
            to_earth = earth_affine(self.earth_origin, traj.sky_shift[i] * (w / cfg.width)) @ np.vstack(
                [to_canvas, [0.0, 0.0, 1.0]])
            earth = cv2.warpAffine(self.earth, to_earth, (S, S), flags=WARP, borderMode=cv2.BORDER_CONSTANT)
        image = blend(stars, earth, self.earth_gain(i))
        lh, lw = layer.mask.shape
        if layer.mask.any():
            np.copyto(image[layer.y0:layer.y0 + lh, layer.x0:layer.x0 + lw], layer.radiance,
                      where=layer.mask[:, :, None])
            y0, y1 = max(layer.y0 - 2, 0), min(layer.y0 + lh + 2, S)
            x0, x1 = max(layer.x0 - 2, 0), min(layer.x0 + lw + 2, S)
            sigma = float(np.hypot(PSF_SIGMA * crop.scale, AA_SIGMA))
            image[y0:y1, x0:x1] = cv2.GaussianBlur(image[y0:y1, x0:x1], (0, 0), sigma)
        if kind == GLARE:
            glare = np.zeros((h, w, 3), np.float32)
            add_glare(glare, rng)
            image += cv2.warpAffine(glare, to_canvas, (S, S), flags=WARP, borderMode=cv2.BORDER_CONSTANT)
        image *= np.float32(255.0 * self.exposure[i])
        self.noise.apply(image, rng)
        np.maximum(image, 0.0, out=image)  # convertScaleAbs below would mirror negatives; it rounds and saturates
        out = cv2.convertScaleAbs(image)
        self._fill_outside_image(out, crop, 0)
        visibility = label.in_image & keypoint_visibility(layer, self.craft.keypoints, R, t, camera,
                                                          self.occlusion_tolerance)
        return Frame(index=i, image=out, R=R, t=t, q=label.q, visibility=visibility, hard=kind, layer=layer)

    def dense(self, frame: Frame) -> np.ndarray:
        """The dense labels `(S, S, 4) uint8` of `frame` (one `frame(i)` returned): `cfg.dense_kind`'s vectors and
        the coverage of the crop camera's pixels, `BACKGROUND` outside the camera's image (as the shard's warp
        fills)."""
        crop = self.labels[frame.index].crop
        out = dense_labels(frame.layer, self.cfg.dense_kind, self.craft, frame.R, frame.t, self._crop_camera(crop))
        self._fill_outside_image(out, crop, BACKGROUND)
        return out

    def _crop_camera(self, crop: CropTransform) -> Camera:
        """The pinhole camera of `crop`'s `S x S` pixels (module docstring)."""
        return Camera(K=crop.crop_intrinsics(self.camera.K), width=self.spec.size, height=self.spec.size)

    def _fill_outside_image(self, image: np.ndarray, crop: CropTransform, fill: float | tuple) -> None:
        """Set the crop pixels `(S, S, C)` whose centres fall outside the camera's image to `fill`, in place."""
        u = crop.inverse(np.stack([np.arange(crop.size)] * 2, axis=1).astype(np.float64))  # (S, 2) camera pixels
        cols = (u[:, 0] < -0.5) | (u[:, 0] > self.camera.width - 0.5)
        rows = (u[:, 1] < -0.5) | (u[:, 1] > self.camera.height - 0.5)
        image[:, cols] = fill
        image[rows] = fill


def shadow_texels(diameter_px: float) -> int:
    """Texels across the shadow map of a craft `diameter_px` pixels across: one per pixel, within
    `[MIN_SHADOW_TEXELS, SHADOW_TEXELS]` (no finer than a full frame's map, no coarser than a thumbnail's)."""
    return int(np.clip(round(diameter_px), MIN_SHADOW_TEXELS, SHADOW_TEXELS))
