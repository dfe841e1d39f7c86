"""`talon` command line: one sub-command per job; each sub-command's options are in its `--help`."""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from pathlib import Path

from talon.arguments import OneLineParser, parse_command_line
from talon.data.formats import FORMATS, read_dataset
from talon.errors import InputError, reporting_input_errors
from talon.signals import Stopped, exit_status, stopping_on_signals


def _inspect(args: argparse.Namespace) -> int:
    from talon.data.preview import contact_sheet
    from talon.data.summary import format_summary, summarize_dataset

    ds = read_dataset(args.data, args.format, args.split)
    summary = summarize_dataset(ds)
    print(json.dumps(summary, indent=2) if args.json else format_summary(summary))
    if args.preview:
        print(f"preview: {contact_sheet(ds, Path(args.preview))}")
    return 0


def _params(args: argparse.Namespace) -> int:
    from talon.config import load_config
    from talon.model.summary import format_table, parameter_table

    cfg = load_config(args.config, args.overrides)
    rows = parameter_table(cfg, num_keypoints=args.keypoints)
    print(json.dumps(rows, indent=2) if args.json else format_table(rows))
    return 0


def _synth(args: argparse.Namespace) -> int:
    from talon.data.synthetic import run_from_args

    run_from_args(args)
    return 0


def _shard(args: argparse.Namespace) -> int:
    from talon.data.shards import ShardSpec, write_shards

    ds = read_dataset(args.data, args.format, args.split)
    spec = ShardSpec(size=args.size, crop=args.crop, margin=args.margin, dense=args.dense)
    manifest = write_shards(ds, args.out, spec, workers=args.workers)
    print(f"{args.out}: {manifest['frames']} frames of {manifest['sequences']} sequences, "
          f"{manifest['crop']} crops at {manifest['size']}x{manifest['size']}")
    return 0


def _demo(args: argparse.Namespace) -> int:
    from talon.demo import run_demo

    return run_demo(Path(args.workdir), smoke_test=args.smoke_test)


def _train(args: argparse.Namespace) -> int:
    from talon.train.entry import run

    return run(args)


def _pretrain(args: argparse.Namespace) -> int:
    from talon.train.pretrain import run

    return run(args)


def _evaluate(args: argparse.Namespace) -> int:
    from talon.evaluate.cli import run

    return run(args)


def _export(args: argparse.Namespace) -> int:
    from talon.export.cli import run

    return run(args)


def _serve(args: argparse.Namespace) -> int:
    from talon.serve.cli import run

    return run(args)


def _stream(args: argparse.Namespace) -> int:
    from talon.client import run

    return run(args)


def build_parser() -> argparse.ArgumentParser:
    from talon.data.synthetic import add_cli_arguments

    parser = OneLineParser(prog="talon", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)

    p = sub.add_parser("synth", help="generate the synthetic spacecraft dataset in a published layout")
    add_cli_arguments(p)
    p.set_defaults(func=_synth)

    p = sub.add_parser("inspect", help="read a dataset split and print its summary (and a labelled preview)")
    p.add_argument("--data", required=True, help="dataset root folder")
    p.add_argument("--format", required=True, choices=FORMATS)
    p.add_argument("--split", default="train")
    p.add_argument("--preview", help="write a PNG contact sheet of labelled frames here")
    p.add_argument("--json", action="store_true", help="print the summary as JSON")
    p.set_defaults(func=_inspect)

    p = sub.add_parser("shard", help="decode, crop and resize a split once into Parquet clip shards")
    p.add_argument("--data", required=True, help="dataset root folder")
    p.add_argument("--format", required=True, choices=FORMATS)
    p.add_argument("--split", default="train")
    p.add_argument("--out", required=True, help="shard folder or object-store URI (s3://bucket/prefix) to create "
                   "(reused when the inputs match)")
    p.add_argument("--size", type=int, default=512, help="crop side S in pixels")
    p.add_argument("--crop", choices=("bbox", "full"), default="bbox")
    p.add_argument("--margin", type=float, default=0.15, help="box margin on each side, fraction of its side")
    p.add_argument("--dense", action="store_true", help="also carry each frame's dense labels (<frame>.dense.png, "
                   "written by talon synth --dense), for model.dense_head")
    p.add_argument("--workers", type=int, default=2, help="processes (one sequence each at a time)")
    p.set_defaults(func=_shard)

    p = sub.add_parser("params", help="trainable / frozen / total parameters per part of a configuration")
    p.add_argument("--config", default="vitb16_paper", help="preset name or YAML path")
    p.add_argument("--keypoints", type=int, default=11, help="number of keypoints K (decoder output)")
    p.add_argument("--json", action="store_true")
    p.add_argument("overrides", nargs="*", help="dotted overrides, e.g. model.adapter.depth=4")
    p.set_defaults(func=_params)

    from talon.train.entry import add_arguments as add_train_arguments

    p = sub.add_parser("train", help="train one run on Ray (local or the cluster of `ray job submit`)")
    add_train_arguments(p)
    p.set_defaults(func=_train)

    from talon.train.pretrain import add_arguments as add_pretrain_arguments

    p = sub.add_parser("pretrain", help="pretrain the stand-in DINOv3-architecture backbone on random spacecraft")
    add_pretrain_arguments(p)
    p.set_defaults(func=_pretrain)

    from talon.train.sweep_cli import add_report_arguments, add_sweep_arguments, run_report_command, run_sweep_command

    p = sub.add_parser("sweep", help="sweep a search space on Ray Tune (ASHA), nested MLflow runs, ablation table")
    add_sweep_arguments(p)
    p.set_defaults(func=run_sweep_command)

    p = sub.add_parser("report", help="the ablation table of a sweep from its MLflow runs (markdown, CSV, plot)")
    add_report_arguments(p)
    p.set_defaults(func=run_report_command)

    from talon.evaluate.cli import add_arguments as add_evaluate_arguments

    p = sub.add_parser("evaluate", help="a model on a dataset split: per-frame CSV, summary, plots, MLflow run")
    add_evaluate_arguments(p, actors=0)
    p.set_defaults(func=_evaluate)

    from talon.export.cli import add_arguments as add_export_arguments

    p = sub.add_parser("export", help="a trained model to ONNX (and INT8), with a parity report against torch")
    add_export_arguments(p)
    p.set_defaults(func=_export)

    from talon.serve.cli import add_arguments as add_serve_arguments

    p = sub.add_parser("serve", help="the pose HTTP service (Ray Serve, FastAPI) for a registered model or checkpoint")
    add_serve_arguments(p)
    p.set_defaults(func=_serve)

    from talon.client import add_arguments as add_stream_arguments

    p = sub.add_parser("stream", help="stream a folder of frames to the service's WS /v1/stream, print each pose")
    add_stream_arguments(p)
    p.set_defaults(func=_stream)

    p = sub.add_parser("demo", help="the main job on the embedded default (synthetic data, local work folder)")
    p.add_argument("--workdir", default="work", help="folder for data, runs and MLflow store")
    p.add_argument("--smoke-test", action="store_true", help="a tiny dataset, for tests")
    p.set_defaults(func=_demo)
    return parser


TRACKED = frozenset({"train", "pretrain", "sweep", "report", "evaluate", "export", "serve", "demo"})
"""The verbs that talk to MLflow: an unreachable tracking server is refused before they start."""


def _run(args: argparse.Namespace) -> int:
    """The verb, once the options every verb shares are checked: a work folder, a reachable MLflow server."""
    workdir = getattr(args, "workdir", None)
    if workdir is not None and Path(workdir).exists() and not Path(workdir).is_dir():
        raise InputError(f"--workdir {workdir}: exists and is not a folder")
    if args.command in TRACKED:
        from talon.tracking import check_tracking_uri

        check_tracking_uri()
    return args.func(args)


def main(argv: Sequence[str] | None = None) -> int:
    args = parse_command_line(build_parser(), argv)
    prog = f"talon {args.command}"
    with stopping_on_signals():
        try:
            return reporting_input_errors(prog, lambda: _run(args))
        except (Stopped, KeyboardInterrupt) as stop:
            print(f"{prog}: stopped ({stop or 'SIGINT'})", file=sys.stderr)
            return exit_status(stop)


if __name__ == "__main__":
    sys.exit(main())
