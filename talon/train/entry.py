"""`ray_jobs/train.py` and `talon train`: one training run from the command line."""

from __future__ import annotations

import argparse
from collections.abc import Sequence
from pathlib import Path

from talon.cli.arguments import OneLineParser, parse_command_line
from talon.cli.errors import InputError, reporting_input_errors
from talon.config.schema import load_config
from talon.data.embedded import SMOKE, ensure_synthetic
from talon.data.formats import FORMATS


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--config", default="tiny_cpu", help="preset name or YAML path")
    p.add_argument("--data", help="dataset root; default: the embedded synthetic dataset under --workdir")
    p.add_argument("--format", default="spades", choices=FORMATS)
    p.add_argument("--workdir", default="work", help="holds data, shards, Ray storage, mlflow.db, mlartifacts/")
    p.add_argument("--storage", help="Ray Train storage: a folder or an object-store URI such as s3://bucket/talon "
                   "(endpoint and keys from the standard AWS_* variables; default: <workdir>/ray_results)")
    p.add_argument("--run-name", default=None, help="stable run name (default: the preset's name); "
                   "starting a run of an existing name resumes it")
    p.add_argument("--experiment", default="talon")
    p.add_argument("--cpus-per-worker", type=float, default=1.0)
    p.add_argument("--register", metavar="ALIAS", help="register the best checkpoint as model `talon` with ALIAS")
    p.add_argument("--smoke-test", action="store_true",
                   help="tiny generated dataset, the tiny preset, 2 epochs with 2 workers")
    p.add_argument("overrides", nargs="*", help="dotted overrides, e.g. optim.epochs=4")


def run(args: argparse.Namespace) -> int:
    from talon.cluster.session import connect
    from talon.storage.location import storage_uri
    from talon.train.driver import TrainJob, fit, start_tracking  # Ray loads here, not for `--help`

    overrides = list(args.overrides)
    if args.smoke_test:
        overrides = ["optim.epochs=2", "optim.warmup_epochs=1", "train.num_workers=2", *overrides]
    cfg = load_config(args.config, overrides)
    workdir = Path(args.workdir)
    if args.data and not Path(args.data).is_dir():
        raise InputError(f"--data {args.data}: no such dataset folder")
    storage_uri(args.storage, workdir)  # a storage URI that cannot be opened or reached is refused before Ray starts
    data = Path(args.data) if args.data else ensure_synthetic(workdir, SMOKE, fmt=args.format)
    run_name = args.run_name or Path(args.config).stem + ("-smoke" if args.smoke_test else "")
    job = TrainJob(cfg=cfg, workdir=workdir, data=data, format=args.format, run_name=run_name,
                   experiment=args.experiment, cpus_per_worker=args.cpus_per_worker, register_alias=args.register,
                   storage=args.storage)
    connect()
    store, run_id = start_tracking(job)
    outcome = fit(job, store, run_id)
    print(f"run {run_name} ({run_id}): {len(outcome.history)} epochs")
    for row in outcome.history:
        print(f"  epoch {row['epoch']:.0f}: train/loss {row.get('train/loss', float('nan')):.4f}  "
              f"val/E_P {row.get('val/E_P', float('nan')):.4f}  val/E_R_deg {row.get('val/E_R_deg', float('nan')):.2f}")
    print(f"best checkpoint: {outcome.best_checkpoint}")
    print(f"MLflow store: {store.tracking_uri}\n  open it with: {store.ui_command(job.experiment)}")
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    parser = OneLineParser(prog="ray_jobs/train.py", description="Train TALON on Ray (one run).")
    add_arguments(parser)
    args = parse_command_line(parser, argv)

    def job() -> int:
        from talon.tracking.runs import (
            check_tracking_uri,  # an unreachable MLflow server: refused before anything starts
        )

        check_tracking_uri()
        return run(args)

    return reporting_input_errors(parser.prog, job)
