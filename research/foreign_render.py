"""A foreign render of a SPADES split (issue 42 item 3): the same frames and poses seen through another camera
chain, for the zero-shot figures of a model that trained on this project's renderer only.

The chain, applied to each image of the split in this order:
1. a lens with distortion: OpenCV's radial-tangential model `(k1, k2, p1, p2, k3)` (default barrel, k1 -0.12,
   k2 0.03). Each output pixel takes the pinhole image's value at its undistorted place (`cv2.undistortPoints`,
   then `cv2.remap`), so a body point lands where `cv2.projectPoints` with those coefficients puts it, and the
   dataset's `camera.json` carries them: labels (poses) are unchanged and the keypoints a reader derives from
   them are the distorted projections;
2. blur: a motion streak of `--motion` pixels in a direction drawn per sequence, then a Gaussian of `--blur` px;
3. JPEG at `--jpeg` quality.
Other lights come from the generator itself, before this chain: `talon synth` with the held-out seed and other
`--sun-phase-deg`, `--earth-rate` and `--exposure-jitter` draws the same trajectories (each interval is sampled
with the same random draws) under another sun and more of the Earth.

    python research/foreign_render.py DATA OUT [--split test] [--k1 -0.12] [--k2 0.03] [--motion 7] [--blur 1.2]
                                      [--jpeg 40] [--seed 0]
    python research/foreign_render.py --smoke-test     # a tiny generated split, read back with its lens

OUT is new (never replaced) and appears only when complete. It holds the split, `camera.json` with the lens,
`keypoints.json`, and `foreign_render.json` (the source, the chain's parameters, this command).
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import tempfile
from pathlib import Path

import cv2
import numpy as np
from tqdm import tqdm

from talon.cli.errors import InputError
from talon.data.formats import read_dataset
from talon.geometry.camera import Camera
from talon.storage.files import atomic_write_json, staged_dir


class ForeignRenderError(ValueError):
    """An input the foreign render cannot use: printed as one line, exit status 2."""


def lens_maps(camera: Camera, dist: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """For every pixel `(v, u)` of the distorted image, where to sample the pinhole image of `camera`: two
    `(H, W)` float32 maps for `cv2.remap`. The pinhole pixel is `K undistort(K^-1 (u, v))`."""
    u, v = np.meshgrid(np.arange(camera.width, dtype=np.float64), np.arange(camera.height, dtype=np.float64))
    pixels = np.stack([u, v], axis=-1).reshape(-1, 1, 2)  # (H W, 1, 2)
    undistorted = cv2.undistortPoints(pixels, camera.K, dist, P=camera.K,
                                      criteria=(cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 40, 1e-6))
    maps = undistorted.reshape(camera.height, camera.width, 2).astype(np.float32)
    return maps[..., 0], maps[..., 1]


def motion_kernel(length: int, angle_rad: float) -> np.ndarray:
    """A normalised streak through the centre of an `(L, L)` float32 kernel at `angle_rad`, from end to end of
    the kernel along that direction (`length` pixels along an axis, fewer on a diagonal); the identity for
    `length` below 2."""
    size = max(int(length), 1)
    kernel = np.zeros((size, size), np.float32)
    c = (size - 1) / 2.0
    d = np.array([np.cos(angle_rad), np.sin(angle_rad)]) * c
    cv2.line(kernel, (int(round(c - d[0])), int(round(c - d[1]))), (int(round(c + d[0])), int(round(c + d[1]))),
             1.0, 1)
    return kernel / kernel.sum()


def foreign_image(image: np.ndarray, maps: tuple[np.ndarray, np.ndarray], kernel: np.ndarray, blur: float,
                  jpeg: int) -> bytes:
    """One image `(H, W, 3)` uint8 through the lens, the blur and JPEG: the encoded file's bytes."""
    out = cv2.remap(image, maps[0], maps[1], cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0)
    if kernel.shape[0] > 1:
        out = cv2.filter2D(out, -1, kernel)
    if blur > 0:
        out = cv2.GaussianBlur(out, (0, 0), blur)
    ok, encoded = cv2.imencode(".jpg", out, [cv2.IMWRITE_JPEG_QUALITY, int(jpeg)])
    if not ok:
        raise RuntimeError("JPEG encoding failed")
    return encoded.tobytes()


def write_foreign(data: Path, out: Path, split: str, dist: np.ndarray, motion: int, blur: float, jpeg: int,
                  seed: int, command: str) -> Path:
    """Write the foreign render of `data`'s `split` to the new folder `out` (staged: complete or absent)."""
    if out.exists():
        raise ForeignRenderError(f"OUT {out}: exists; give a new folder")
    ds = read_dataset(data, "spades", split)
    camera = Camera.from_json(data / "camera.json")
    if np.any(camera.dist):
        raise ForeignRenderError(f"DATA {data}: its camera has distortion {camera.dist.tolist()}; the lens needs a "
                                 "pinhole source")
    foreign = Camera(K=camera.K, width=camera.width, height=camera.height, dist=dist)
    maps = lens_maps(camera, foreign.dist)
    rng = np.random.default_rng(seed)
    with staged_dir(out) as tmp:
        for seq in tqdm(ds.sequences, desc=f"foreign render {split}", unit="seq"):
            kernel = motion_kernel(motion, rng.uniform(0, np.pi))
            src_dir = data / split / seq.id
            dst = tmp / split / seq.id / "images"
            dst.mkdir(parents=True)
            shutil.copy2(src_dir / "labels.csv", dst.parent / "labels.csv")
            for frame in seq.frames:
                if frame.image.suffix.lower() not in (".jpg", ".jpeg"):
                    raise ForeignRenderError(f"{frame.image}: not a JPEG; the chain ends in JPEG")
                image = cv2.imread(str(frame.image), cv2.IMREAD_COLOR)
                if image is None:
                    raise ForeignRenderError(f"{frame.image}: not a readable image")
                (dst / frame.image.name).write_bytes(foreign_image(image, maps, kernel, blur, jpeg))
        shutil.copy2(data / "keypoints.json", tmp / "keypoints.json")
        atomic_write_json(tmp / "camera.json", foreign.to_json())
        atomic_write_json(tmp / "foreign_render.json", {
            "source": str(data), "split": split, "dist": foreign.dist.tolist(), "motion_px": motion,
            "blur_sigma_px": blur, "jpeg_quality": jpeg, "seed": seed, "command": command})
    return out


def smoke_test() -> None:
    """A tiny generated split through a strong lens, read back: its keypoints are the distorted projections."""
    from talon.data.synthetic import SynthConfig, generate

    with tempfile.TemporaryDirectory() as tmp:
        data = generate(Path(tmp) / "data", SynthConfig(format="spades", sequences=5, frames=3, width=320,
                                                        height=180, seed=3), progress=False)
        out = write_foreign(data, Path(tmp) / "foreign", "test", np.array([-0.2, 0.05, 0, 0, 0]), 5, 1.0, 40, 0,
                            "smoke")
        ds, base = read_dataset(out, "spades", "test"), read_dataset(data, "spades", "test")
        shift = [np.abs(a.keypoints_2d - b.keypoints_2d).max() for s, t in zip(ds.sequences, base.sequences,
                                                                               strict=True)
                 for a, b in zip(s.frames, t.frames, strict=True)]
        print(f"{sum(len(s.frames) for s in ds.sequences)} frames written; the lens moves keypoints by up to "
              f"{max(shift):.1f} px")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("data", nargs="?", type=Path, help="a SPADES dataset (pinhole camera)")
    parser.add_argument("out", nargs="?", type=Path, help="the new dataset folder")
    parser.add_argument("--split", default="test")
    parser.add_argument("--k1", type=float, default=-0.12)
    parser.add_argument("--k2", type=float, default=0.03)
    parser.add_argument("--motion", type=int, default=7, help="motion streak length, pixels")
    parser.add_argument("--blur", type=float, default=1.2, help="Gaussian sigma, pixels")
    parser.add_argument("--jpeg", type=int, default=40, help="JPEG quality, 1-100")
    parser.add_argument("--seed", type=int, default=0, help="draws each sequence's streak direction")
    parser.add_argument("--smoke-test", action="store_true")
    args = parser.parse_args(argv)
    if args.smoke_test:
        smoke_test()
        return 0
    if args.data is None or args.out is None:
        parser.error("DATA and OUT are required (or --smoke-test)")
    if not 1 <= args.jpeg <= 100:
        parser.error(f"--jpeg {args.jpeg}: must be 1-100")
    if args.motion < 0 or args.blur < 0:
        parser.error(f"--motion {args.motion} / --blur {args.blur}: must not be negative")
    try:
        write_foreign(args.data, args.out, args.split, np.array([args.k1, args.k2, 0.0, 0.0, 0.0]), args.motion,
                      args.blur, args.jpeg, args.seed, " ".join(["python", "research/foreign_render.py",
                                                                 *sys.argv[1:]]))
    except (ForeignRenderError, InputError) as err:
        parser.exit(2, f"{parser.prog}: error: {err}\n")
    print(f"wrote {args.out} ({json.dumps({'k1': args.k1, 'k2': args.k2, 'motion': args.motion, 'blur': args.blur})}"
          f", JPEG {args.jpeg})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
