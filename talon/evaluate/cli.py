"""`talon evaluate` and `ray_jobs/evaluate.py`: the same arguments; `--actors 0` evaluates in this process,
`--actors N` spreads the sequences over N model actors on Ray (the default of `ray_jobs/evaluate.py`)."""

from __future__ import annotations

import argparse
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING

from talon.cli.arguments import OneLineParser
from talon.cli.errors import InputError, reporting_input_errors
from talon.config.settings import parse_overrides
from talon.data.formats import FORMATS
from talon.evaluate import CROP_MODES, MODES
from talon.inference import BACKENDS, DEFAULT_MODEL, MODEL_HELP

if TYPE_CHECKING:
    from talon.data.formats.base import Dataset
    from talon.evaluate.predict import SequencePrediction
    from talon.inference.source import ModelSource


def add_arguments(p: argparse.ArgumentParser, actors: int) -> None:
    p.add_argument("--model", default=DEFAULT_MODEL, help=MODEL_HELP)
    p.add_argument("--data", required=True, type=Path, help="dataset root (its camera is used: cross-domain works)")
    p.add_argument("--format", default="spades", choices=FORMATS)
    p.add_argument("--split", default="test")
    p.add_argument("--crop", default="gt", choices=CROP_MODES,
                   help="gt: around the label box (the paper's protocol); full: found on the full frame; "
                        "tracking: following the previous window's prediction")
    p.add_argument("--out", help="output folder or object-store URI (s3://bucket/prefix: written under --workdir, "
                   "then uploaded; default: <workdir>/evaluations/<model>_<data>_<split>_<crop>)")
    p.add_argument("--workdir", type=Path, default=Path("work"), help="holds mlflow.db and mlartifacts/")
    p.add_argument("--backbone-weights", help="where the backbone file is now, if it moved since training")
    p.add_argument("--precision", choices=("auto", "bf16", "fp32"),
                   help="the torch backend's precision (default: the checkpoint's, normally auto: bf16 where native)")
    p.add_argument("--readout", choices=("peak", "expectation"),
                   help="how PnP reads each heatmap (`model.decoder.readout`; default: the checkpoint's, normally "
                        "peak: its mode; expectation: DSNT's mean, the paper's)")
    p.add_argument("--no-mlflow", action="store_true", help="write the folder only, log no MLflow run")
    p.add_argument("--backend", default="torch", choices=BACKENDS,
                   help="torch: the checkpoint; onnx / onnx-int8: its export (`talon export`), same crops and PnP")
    p.add_argument("--mode", default="offline", choices=MODES,
                   help="offline: windows covering every frame once; online: each frame from the causal window "
                   "ending at it, as the stream answers; both: the two and their difference")
    p.add_argument("--actors", type=int, default=actors, help="model actors on Ray (0: evaluate in this process)")
    p.add_argument("--cpus-per-actor", type=float, default=1.0)


def run(args: argparse.Namespace) -> int:
    from talon.evaluate.job import EvalJob, predict_local, run_evaluation
    from talon.inference import PoseEstimator
    from talon.tracking.runs import Store

    if args.actors < 0:
        raise InputError(f"--actors: expected 0 or more, got {args.actors}")
    given = {"model.backbone.weights": args.backbone_weights, "optim.precision": args.precision,
             "model.decoder.readout": args.readout}
    overrides = parse_overrides([f"{key}={value}" for key, value in given.items() if value])
    job = EvalJob(model=args.model, data=args.data, format=args.format, split=args.split, crop=args.crop,
                  out=args.out, workdir=args.workdir, overrides=overrides, mlflow=not args.no_mlflow,
                  backend=args.backend, mode=args.mode)
    if args.actors:
        from talon.cluster.session import connect
        from talon.evaluate.distributed import predict_on_ray

        connect()
        tracking_uri = Store.for_workdir(args.workdir).tracking_uri

        def predict(source: ModelSource, dataset: Dataset, online: bool) -> Iterable[SequencePrediction]:
            return predict_on_ray(job, source, dataset, tracking_uri, args.actors, args.cpus_per_actor, online)
    else:
        estimators: list[PoseEstimator] = []  # loaded once, for both modes

        def predict(source: ModelSource, dataset: Dataset, online: bool) -> Iterable[SequencePrediction]:
            if not estimators:
                estimators.append(PoseEstimator.load(source.folder, job.backend, overrides))
            return predict_local(estimators[0], dataset, job.crop, online)

    result = run_evaluation(job, predict)
    print((result.out / "summary.md").read_text())
    print(f"per-frame CSV, summary and plots: {result.out}" + (f", uploaded to {result.uri}" if result.uri else ""))
    if result.run_id:
        print(f"MLflow evaluation run {result.run_id} in {Store.for_workdir(args.workdir).tracking_uri}")
    return 0


def main(argv: Sequence[str] | None = None, prog: str = "ray_jobs/evaluate.py", actors: int = 2) -> int:
    """The evaluation command line: `ray_jobs/evaluate.py` (Ray actors by default), or `talon evaluate`'s
    (`actors=0`: in-process) for callers such as the demo."""
    parser = OneLineParser(prog=prog, description="Evaluate a TALON model.")
    add_arguments(parser, actors=actors)
    args = parser.parse_args(argv)

    def job() -> int:
        from talon.tracking.runs import (
            check_tracking_uri,  # an unreachable MLflow server: refused before anything starts
        )

        check_tracking_uri()
        return run(args)

    return reporting_input_errors(parser.prog, job)
