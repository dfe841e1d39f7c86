"""`ray_jobs/sweep.py`, `talon sweep` and `talon report`: run a search space on Ray Tune, print its table."""

from __future__ import annotations

import argparse
from collections.abc import Sequence
from importlib import resources
from pathlib import Path

from talon.cli.arguments import OneLineParser, parse_command_line
from talon.cli.errors import InputError, reporting_input_errors
from talon.config.settings import parse_overrides
from talon.train.space import load_space

SMOKE_SPACE = resources.files("talon.train") / "spaces" / "smoke.yaml"  # package data: the demo's sweep
SMOKE_EPOCHS = 2  # `--smoke-test` trains every trial this long, whatever its space says


def add_sweep_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--space", type=Path, help="search space YAML (see search_spaces/README.md)")
    p.add_argument("--workdir", type=Path, default=Path("work"),
                   help="holds data, shards, Ray storage, mlflow.db, mlartifacts/, reports/")
    p.add_argument("--storage", help="Tune/Train storage URI shared by the cluster (default: <workdir>/ray_results)")
    p.add_argument("--experiment", default="talon")
    p.add_argument("--alias", default="champion", help="alias given to the best trial's registered model")
    p.add_argument("--resume", action="store_true",
                   help="finish an interrupted sweep, keeping its finished trials (Tune's grid from the start when "
                        "its state is gone)")
    p.add_argument("--smoke-test", action="store_true",
                   help="the smallest synthetic data and 2 epochs; the packaged smoke space unless --space is given")
    p.add_argument("overrides", nargs="*", help="dotted config overrides applied to every trial")


def run_sweep_command(args: argparse.Namespace) -> int:
    from talon.cluster.session import connect  # Ray loads here, not for `--help`
    from talon.storage.location import storage_uri
    from talon.train.report import check_report_folder
    from talon.train.tune import Sweep, run_sweep

    if args.space is None and not args.smoke_test:
        raise InputError("--space: a search space file is required (or --smoke-test)")
    with resources.as_file(SMOKE_SPACE) as smoke_path:
        space = load_space(args.space or smoke_path)
    overrides = parse_overrides(args.overrides)
    if args.smoke_test:  # the smallest embedded data and SMOKE_EPOCHS, whatever the space says
        smoke = space.dataset.model_copy(update={"root": None, "synthetic": "smoke"})
        space = space.model_copy(update={"dataset": smoke})
        overrides = {"optim.epochs": SMOKE_EPOCHS, **overrides}
    sweep = Sweep(space=space, workdir=args.workdir, overrides=overrides,
                  experiment=args.experiment, alias=args.alias, storage=args.storage)
    storage_uri(args.storage, args.workdir)  # a storage URI that cannot be opened or reached: refused before Ray
    check_report_folder(args.workdir / "reports" / space.name)
    connect()
    out = run_sweep(sweep, resume=args.resume)
    print(f"\nsweep {space.name}: {len(out['table'].rows)} trials, {out['errors']} errored "
          f"(MLflow parent run {out['parent_run_id']})\n")
    print(out["table"].markdown())
    print(f"report: {args.workdir / 'reports' / space.name}")
    from talon.tracking.runs import Store

    print(f"open MLflow with: {Store.for_workdir(args.workdir).ui_command(args.experiment)}")
    return 1 if out["errors"] else 0


def add_report_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--sweep", required=True, help="the sweep's name (its search space's `name`)")
    p.add_argument("--workdir", type=Path, default=Path("work"))
    p.add_argument("--experiment", default="talon")
    p.add_argument("--metric", default="val/E_P")
    p.add_argument("--mode", default="min", choices=("min", "max"))


def run_report_command(args: argparse.Namespace) -> int:
    from talon.tracking.runs import Store, ensure_experiment, find_run
    from talon.train.report import ablation_table, check_report_folder, log_report

    check_report_folder(args.workdir / "reports" / args.sweep)
    store = Store.for_workdir(args.workdir)
    experiment_id = ensure_experiment(store, args.experiment)
    parent = find_run(store, experiment_id, f"sweep/{args.sweep}")
    if parent is None:
        raise InputError(f"--sweep {args.sweep!r}: no sweep run of that name in experiment {args.experiment!r} "
                         f"at {store.tracking_uri}")
    table = ablation_table(store, experiment_id, parent, args.metric, args.mode)
    files = log_report(store, parent, table, args.workdir / "reports" / args.sweep)
    print(table.markdown())
    print("\n".join(f"{kind}: {path}" for kind, path in files.items()))
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    parser = OneLineParser(prog="ray_jobs/sweep.py", description="Sweep a TALON search space on Ray Tune.")
    add_sweep_arguments(parser)
    args = parse_command_line(parser, argv)

    def job() -> int:
        from talon.tracking.runs import (
            check_tracking_uri,  # an unreachable MLflow server: refused before anything starts
        )

        check_tracking_uri()
        return run_sweep_command(args)

    return reporting_input_errors(parser.prog, job)
