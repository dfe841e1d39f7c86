"""`talon pretrain`: the stand-in foundation backbone, made here because no DINOv3 weights can be downloaded.

The DINOv3-architecture ViT of the `pretrain_cpu` preset is trained whole (`model.backbone.trainable`, no
adapters) on random spacecraft (`SynthConfig.craft = 'random'`: a new geometry and set of materials per
sequence, never the target, at random attitudes, ranges, lighting and backgrounds) to find the 8 corners of
each craft's box: generic keypoints that carry over to any spacecraft. The preset trains on `data.source: render`:
every clip a new random craft rendered at crop size, so the dataset's training split only sets an epoch's
length; its validation split is the fixed set the best checkpoint is chosen on. `model.dense_head=true` adds the
dense objective (`talon.model.dense`: each patch's dense vectors and coverage, rendered with the data): surface
normals, in the camera frame or (`loss.dense_frame=body`) the craft's own, or (`loss.dense_kind=coords`, body
frame) each pixel's object coordinates, which part of the craft it shows. It runs on the same machinery as
`talon train` (shards, the Ray Data clip stream, `TorchTrainer` DDP workers, checkpoints, resume by run name,
an MLflow run), so a user with GPUs pretrains a larger one the same way, with a bigger preset and more data.

Outputs, beside each other: `<out>.pth`, the backbone's weights in the official DINOv3 key layout (the strict
loader reads it as it reads a downloaded checkpoint), and `<out>.json`, its recipe: the resolved config, the
data parameters, epochs and optimizer steps, validation figures, the MLflow run and the file's sha256. Both
are written atomically and logged to the run.
"""

from __future__ import annotations

import argparse
import os
import tempfile
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal

from talon.cli.errors import InputError
from talon.config.schema import BUILTIN_DIR, DENSE_KINDS, TalonConfig, dump_yaml, load_config
from talon.data.dense import dense_suffix
from talon.data.formats.base import CARD
from talon.data.synthetic import SynthConfig, generate
from talon.storage.files import atomic_write_json, check_file_output, file_sha256

if TYPE_CHECKING:
    from talon.tracking.runs import Store

PRESET = "pretrain_cpu"
EXPERIMENT = "talon-pretrain"
STANDIN = "standin"  # `builtin:standin` names BUILTIN_DIR / standin.pth, the stand-in pretrained from scratch
DEFAULT_OUT = BUILTIN_DIR / f"{STANDIN}.pth"
COMMAND = "talon pretrain"
REPORTED = ("val/loss_hm", "val/loss_dense", "val/E_R_deg", "val/E_t_norm", "val/E_P")  # those a run logs


@dataclass(frozen=True)
class PretrainData:
    """The random-craft dataset: many short sequences (each a new craft), rendered small."""

    sequences: int = 10000
    frames: int = 4
    image: int = 384
    seed: int = 1000  # other seeds than the embedded target datasets' (0, 7, ...)
    dense: bool = False  # with each frame's dense labels, for `model.dense_head` (`talon.data.dense`)
    dense_kind: Literal[DENSE_KINDS] = "normals"  # what they hold: `loss.dense_kind`
    frame_cues: bool = False  # crafts that show their frame: for named corners or body-frame normals

    def synth_config(self) -> SynthConfig:
        return SynthConfig(format="spades", craft="random", sequences=self.sequences, frames=self.frames,
                           width=self.image, height=self.image, seed=self.seed, split_fractions=(0.97, 0.02, 0.01),
                           dense=self.dense, dense_kind=self.dense_kind, frame_cues=self.frame_cues)


SMOKE_DATA = PretrainData(sequences=12, frames=2, image=128, seed=1000)
SMOKE_OVERRIDES = ("optim.epochs=2", "train.batch_size=2", "model.backbone.depth=2", "model.decoder.channels=16")


def data_for(cfg: TalonConfig, data: PretrainData) -> PretrainData:
    """`data` as the objective of `cfg` needs it: a dense head needs each frame's dense labels rendered with it,
    and named corners or body-frame normals need crafts that show their frame."""
    named = not cfg.loss.symmetric or (cfg.model.dense_head and cfg.loss.dense_frame == "body")
    return replace(data, dense=cfg.model.dense_head, dense_kind=cfg.loss.dense_kind, frame_cues=named)


def ensure_data(workdir: Path, data: PretrainData) -> Path:
    """The random-craft dataset under `workdir/data/`, generated once (a complete folder is reused)."""
    cfg = data.synth_config()
    name = (f"random-craft-seed{data.seed}-{data.sequences}x{data.frames}-{data.image}px"
            f"{dense_suffix(data.dense, data.dense_kind)}{'-framed' * data.frame_cues}")
    root = Path(workdir) / "data" / name
    if (root / CARD).is_file():
        print(f"reusing the pretraining data at {root}")
        return root
    print(f"generating the pretraining data at {root}: {data.sequences} random spacecraft x {data.frames} frames")
    return generate(root, cfg)


def export_backbone(checkpoint: Path, out: Path) -> Path:
    """Write the `backbone.*` weights of a fine-tuned checkpoint's `model.pt` to `out` with the prefix removed
    (the official DINOv3 `.pth` layout), atomically."""
    import torch  # not at import time: `talon --help` builds this parser

    state = torch.load(Path(checkpoint) / "model.pt", map_location="cpu", weights_only=True)
    backbone = {k.removeprefix("backbone."): v.contiguous() for k, v in state.items() if k.startswith("backbone.")}
    if not backbone:
        raise InputError(f"{checkpoint}: model.pt holds no backbone weights (was model.backbone.trainable set?)")
    out.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.NamedTemporaryFile(dir=out.parent, prefix=f".{out.name}.", delete=False) as tmp:
        torch.save(backbone, tmp.name)
    os.chmod(tmp.name, 0o644)  # a file to ship and share, not mkstemp's private 0600
    Path(tmp.name).replace(out)
    return out


@dataclass(frozen=True)
class PretrainRun:
    """What one pretraining run is: its data, preset and overrides, run name and optional early stop."""

    data: PretrainData
    overrides: tuple[str, ...] = ()
    run_name: str = STANDIN
    preset: str = PRESET
    stop_after_epoch: int | None = None

    def command(self, out: Path) -> str:
        """The `talon pretrain` line that regenerates this run into `out` (a shipped file by its repository
        path; the default file and run name left out)."""
        shipped = out.resolve().parent == BUILTIN_DIR.resolve()
        shown = Path(BUILTIN_DIR.parent.name, BUILTIN_DIR.name, out.name) if shipped else out
        where = [] if out.resolve() == DEFAULT_OUT.resolve() else [f"--out {shown}"]
        name = [] if self.run_name == STANDIN else [f"--run-name {self.run_name}"]
        stop = [f"--stop-after-epoch {self.stop_after_epoch}"] if self.stop_after_epoch is not None else []
        return " ".join(["talon pretrain", *where, *name, f"--sequences {self.data.sequences}",
                         f"--frames {self.data.frames}", f"--image {self.data.image}", f"--data-seed {self.data.seed}",
                         *stop, *self.overrides])


def run_pretrain(workdir: Path, out: Path, run: PretrainRun) -> dict[str, Any]:
    """Generate the data, train, export the best checkpoint's backbone to `out` and write its recipe beside it;
    returns the recipe. An existing `out` (or recipe) is overwritten only when it is an earlier output of
    `talon pretrain`, checked before anything starts."""
    from talon.cluster.session import connect
    from talon.train.driver import TrainJob, fit, start_tracking  # Ray loads here, not for `--help`

    check_file_output(out, Path(out).with_suffix(".json"), COMMAND)
    cfg = load_config(run.preset, list(run.overrides))
    if not cfg.model.backbone.trainable:
        raise InputError("model.backbone.trainable: pretraining trains the backbone; it must be true")
    run = replace(run, data=data_for(cfg, run.data))
    root = ensure_data(workdir, run.data)
    job = TrainJob(cfg=cfg, workdir=workdir, data=root, format="spades", run_name=run.run_name,
                   experiment=EXPERIMENT, torch_threads=2, cpus_per_worker=1.0, metric="val/loss_hm",
                   stop_after_epoch=run.stop_after_epoch)
    connect()
    store, run_id = start_tracking(job)
    outcome = fit(job, store, run_id)
    return publish(outcome.best_checkpoint, outcome.latest_checkpoint, Path(out), run, store, run_id)


def publish(best_checkpoint: Path, latest_checkpoint: Path, out: Path, run: PretrainRun, store: Store,
            run_id: str) -> dict[str, Any]:
    """Export `best_checkpoint`'s backbone to `out`, check that the strict loader reads it, write the recipe
    `<out>.json` and log both to the MLflow run `run_id`."""
    from talon.model.backbone import build_backbone
    from talon.model.checkpoint import read_state
    from talon.model.weights import load_backbone_weights
    from talon.tracking.runs import log_artifact

    cfg = load_config(run.preset, list(run.overrides))
    weights = export_backbone(best_checkpoint, out)
    load_backbone_weights(build_backbone(cfg.model.backbone), weights, cfg.model.backbone)  # strict: it must load
    latest, _ = read_state(latest_checkpoint)
    best = min(latest.history, key=lambda row: row.get("val/loss_hm", float("inf")))
    recipe = {
        "file": weights.name, "sha256": file_sha256(weights), "preset": run.preset, "overrides": list(run.overrides),
        "stop_after_epoch": run.stop_after_epoch, "config_yaml": dump_yaml(cfg),
        "data": {**asdict(run.data), "synth": run.data.synth_config().to_dict()},
        "epochs": len(latest.history), "steps": latest.step, "best_epoch": int(best["epoch"]),
        "best": {k: best[k] for k in REPORTED if k in best},
        "history": [{k: row[k] for k in ("epoch", "train/loss", "train/loss_hm", "train/loss_dense", *REPORTED)
                     if k in row}
                    for row in latest.history],
        "mlflow": {"tracking_uri": store.tracking_uri, "experiment": EXPERIMENT, "run_id": run_id,
                   "run_name": run.run_name},
        "regenerate": run.command(out),
    }
    card = out.with_suffix(".json")
    atomic_write_json(card, recipe)
    for path in (weights, card):
        log_artifact(store, run_id, path, "backbone")
    return recipe


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--workdir", default="work", help="holds the data, shards, Ray storage and the MLflow store")
    p.add_argument("--out", type=Path, default=DEFAULT_OUT,
                   help="weights file to write; its recipe goes beside it as .json (default: the shipped stand-in)")
    p.add_argument("--run-name", default=STANDIN, help="stable MLflow / Ray run name; an existing one resumes")
    p.add_argument("--sequences", type=int, default=PretrainData.sequences, help="random crafts (one per sequence)")
    p.add_argument("--frames", type=int, default=PretrainData.frames, help="frames per sequence")
    p.add_argument("--image", type=int, default=PretrainData.image, help="rendered image side in pixels")
    p.add_argument("--data-seed", type=int, default=PretrainData.seed)
    p.add_argument("--stop-after-epoch", type=int, help="stop after this 0-based epoch (the schedule still spans "
                   "optim.epochs)")
    p.add_argument("--smoke-test", action="store_true", help="12 crafts x 2 frames, a 2-block model, 2 epochs")
    p.add_argument("overrides", nargs="*", help="dotted overrides of the pretrain_cpu preset, e.g. optim.epochs=4")


def run(args: argparse.Namespace) -> int:
    data = PretrainData(sequences=args.sequences, frames=args.frames, image=args.image, seed=args.data_seed)
    overrides = list(args.overrides)
    if args.smoke_test:
        data, overrides = SMOKE_DATA, [*SMOKE_OVERRIDES, *overrides]
    pretrain_run = PretrainRun(data=data, overrides=tuple(overrides), run_name=args.run_name,
                                stop_after_epoch=args.stop_after_epoch)
    recipe = run_pretrain(Path(args.workdir), args.out, pretrain_run)
    print(f"{args.out}: sha256 {recipe['sha256']}, {recipe['epochs']} epochs, {recipe['steps']} steps, "
          f"best epoch {recipe['best_epoch']}: " + ", ".join(f"{k}={v:.4g}" for k, v in recipe["best"].items()))
    print(f"recipe: {args.out.with_suffix('.json')}; MLflow run {recipe['mlflow']['run_id']} in {EXPERIMENT}")
    return 0
