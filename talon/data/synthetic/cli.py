"""Command-line flags of `talon synth`: one flag per `SynthConfig` field (`--hard-rate` for `hard_rate`, ...)
plus `--out`, `--workers`, `--overwrite` and `--quiet`."""

from __future__ import annotations

import argparse
from pathlib import Path

from talon.config.schema import DENSE_KINDS
from talon.config.settings import validated
from talon.data.synthetic.config import CRAFTS, FORMATS, PROFILES, TARGET_NAMES, SynthConfig
from talon.data.synthetic.generator import generate_dataset

HELP = {
    "format": "layout to write",
    "craft": "target: the target spacecraft (--target or --mesh); random: a new random craft per sequence, "
             "box-corner keypoints",
    "target": "embedded target: tango_like (one canted wing, off-axis dish) or legacy (the first, two equal wings)",
    "mesh": "the target from a mesh file instead (.ply, .obj, .glb, .gltf, .stl; colours map to materials)",
    "keypoints": "JSON of the mesh's named 3D keypoints, in mesh units; unset: --num-keypoints sampled on it",
    "scale": "metres per mesh unit (0.001 for a mesh in millimetres)",
    "num_keypoints": "keypoints chosen by farthest-point sampling on the mesh's vertices, without --keypoints",
    "sequences": "number of sequences (split ~70/15/15 by sequence)",
    "frames": "frames per sequence",
    "seed": "dataset seed (sequence i draws from (seed, i))",
    "width": "image width in pixels",
    "height": "image height in pixels",
    "focal": "focal length in pixels; unset: SPADES' field of view, 1258.6 * width / 1280",
    "fps": "frame rate of the trajectories",
    "range_min": "nearest range, in spacecraft diameters",
    "range_max": "farthest range, in spacecraft diameters",
    "profiles": "range profiles to draw from",
    "fly_around_deg": "angle swept by a fly-around",
    "tumble_rate_deg_s": "tumble rate",
    "nutation_deg": "angle between the spin and a principal axis",
    "sun_phase_deg": "sun - target - camera angle",
    "drift": "pointing drift, fraction of the half image",
    "earth_rate": "fraction of sequences with the Earth's limb behind the target",
    "star_density": "stars per megapixel",
    "hard_rate": "fraction of hard frames (glare or eclipse)",
    "eclipse_share": "fraction of hard frames that are eclipses (the rest glare)",
    "exposure_jitter": "log-range of per-sequence exposure",
    "read_noise": "read noise, digital numbers",
    "shot_noise": "shot noise factor (sigma = read + shot * sqrt(signal))",
    "jpeg_quality": "JPEG quality 1-100",
    "visibility_tolerance": "keypoint occlusion tolerance, in diameters",
    "split_fractions": "fractions of sequences per split",
    "dense": "also write each frame's dense labels (--dense-kind) and coverage beside it, <frame>.dense.png",
    "dense_kind": "what those labels hold: normals (surface normals) or coords (the surface point's offset from the "
                  "craft's box centre over half its diagonal)",
    "frame_cues": "random craft show their frame: boom and dish leaning to +x, wings' -z faces panel backs",
}


def add_cli_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the generator's flags to `parser` (defaults from `SynthConfig`)."""
    parser.add_argument("--out", required=True, type=Path, help="dataset folder to create")
    for name, field in SynthConfig.model_fields.items():
        flag, default = "--" + name.replace("_", "-"), field.default
        kwargs: dict = {"default": default, "help": f"{HELP[name]} (default: %(default)s)"}
        if name == "format":
            kwargs["choices"] = FORMATS
        elif name == "craft":
            kwargs["choices"] = CRAFTS
        elif name == "target":
            kwargs["choices"] = TARGET_NAMES
        elif name == "dense_kind":
            kwargs["choices"] = DENSE_KINDS
        elif isinstance(default, bool):
            kwargs.update(action=argparse.BooleanOptionalAction)
        elif name == "profiles":
            kwargs.update(nargs="+", choices=PROFILES)
        elif isinstance(default, tuple):
            kwargs.update(nargs=len(default), type=float,
                          metavar=("TRAIN", "VAL", "TEST") if len(default) == 3 else ("LOW", "HIGH"))
        else:
            kwargs["type"] = float if name == "focal" else str if default is None else type(default)
        parser.add_argument(flag, **kwargs)
    parser.add_argument("--workers", type=int, default=2, help="processes rendering sequences (default: 2)")
    parser.add_argument("--overwrite", action="store_true", help="replace an earlier dataset of talon synth at --out "
                        "(a folder holding anything else is still refused)")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")


def config_from_args(args: argparse.Namespace) -> SynthConfig:
    """The `SynthConfig` of parsed flags."""
    return validated(SynthConfig, {name: getattr(args, name) for name in SynthConfig.model_fields}, "arguments")


def run_from_args(args: argparse.Namespace) -> Path:
    """Generate the dataset the flags describe; print and return where it went."""
    cfg = config_from_args(args)
    out = generate_dataset(args.out, cfg, workers=args.workers, progress=not args.quiet, overwrite=args.overwrite)
    print(f"{out}: {cfg.sequences} sequences x {cfg.frames} frames, {cfg.width}x{cfg.height}, {cfg.format} layout")
    return out
