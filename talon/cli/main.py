"""`talon` command line: one sub-command per job; each sub-command's options are in its `--help`."""

from __future__ import annotations

import argparse
import importlib
import json
import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

from talon.cli.arguments import OneLineParser, parse_command_line
from talon.cli.errors import InputError, reporting_input_errors
from talon.cli.signals import Stopped, exit_status, stopping_on_signals
from talon.data.formats import FORMATS, read_dataset


def _inspect(args: argparse.Namespace) -> int:
    from talon.data.preview import contact_sheet
    from talon.data.summary import format_summary, summarize_dataset

    ds = read_dataset(args.data, args.format, args.split)
    summary = summarize_dataset(ds)
    print(json.dumps(summary, indent=2) if args.json else format_summary(summary))
    if args.preview:
        print(f"preview: {contact_sheet(ds, Path(args.preview))}")
    return 0


def _inspect_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--data", required=True, help="dataset root folder")
    p.add_argument("--format", required=True, choices=FORMATS)
    p.add_argument("--split", default="train")
    p.add_argument("--preview", help="write a PNG contact sheet of labelled frames here")
    p.add_argument("--json", action="store_true", help="print the summary as JSON")


def _params(args: argparse.Namespace) -> int:
    from talon.config.schema import load_config
    from talon.model.summary import format_table, parameter_table

    cfg = load_config(args.config, args.overrides)
    rows = parameter_table(cfg, num_keypoints=args.keypoints)
    print(json.dumps(rows, indent=2) if args.json else format_table(rows))
    return 0


def _params_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--config", default="vitb16_paper", help="preset name or YAML path")
    p.add_argument("--keypoints", type=int, default=11, help="number of keypoints K (decoder output)")
    p.add_argument("--json", action="store_true")
    p.add_argument("overrides", nargs="*", help="dotted overrides, e.g. model.adapter.depth=4")


def _shard(args: argparse.Namespace) -> int:
    from talon.data.shards import ShardSpec, write_shards

    ds = read_dataset(args.data, args.format, args.split)
    spec = ShardSpec(size=args.size, crop=args.crop, margin=args.margin, dense=args.dense)
    manifest = write_shards(ds, args.out, spec, workers=args.workers)
    print(f"{args.out}: {manifest['frames']} frames of {manifest['sequences']} sequences, "
          f"{manifest['crop']} crops at {manifest['size']}x{manifest['size']}")
    return 0


def _shard_arguments(p: argparse.ArgumentParser) -> None:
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


def _synth(args: argparse.Namespace) -> int:
    from talon.data.synthetic import run_from_args

    run_from_args(args)
    return 0


def _evaluate_arguments(p: argparse.ArgumentParser) -> None:
    from talon.evaluate.cli import add_arguments

    add_arguments(p, actors=0)  # `talon evaluate` runs in this process unless told `--actors N`


def _demo(args: argparse.Namespace) -> int:
    from talon.cli.demo import run_demo

    return run_demo(Path(args.workdir), smoke_test=args.smoke_test)


def _demo_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--workdir", default="work", help="folder for data, runs and MLflow store")
    p.add_argument("--smoke-test", action="store_true", help="a tiny dataset, for tests")


Handler = Callable[[argparse.Namespace], int]
Arguments = Callable[[argparse.ArgumentParser], None]


@dataclass(frozen=True)
class Verb:
    """One sub-command: `talon NAME` with `help` in `talon --help`. `arguments` and `handler` are functions, or
    `"module:function"` names imported only when the verb is parsed or run (so that `talon --help` and
    `build_parser` load neither Ray nor torch); `tracked` verbs talk to MLflow, and an unreachable tracking server
    is refused before they start."""

    name: str
    help: str
    arguments: Arguments | str
    handler: Handler | str
    tracked: bool = False

    def resolve(self, ref: Arguments | Handler | str) -> Callable:
        """`ref` itself, or the function its `"module:function"` name names (imported now)."""
        if not isinstance(ref, str):
            return ref
        module, _, attr = ref.partition(":")
        return getattr(importlib.import_module(module), attr)


VERBS = (
    Verb("synth", "generate the synthetic spacecraft dataset in a published layout",
         "talon.data.synthetic:add_cli_arguments", _synth),
    Verb("inspect", "read a dataset split and print its summary (and a labelled preview)", _inspect_arguments,
         _inspect),
    Verb("shard", "decode, crop and resize a split once into Parquet clip shards", _shard_arguments, _shard),
    Verb("params", "trainable / frozen / total parameters per part of a configuration", _params_arguments, _params),
    Verb("train", "train one run on Ray (local or the cluster of `ray job submit`)",
         "talon.train.entry:add_arguments", "talon.train.entry:run", tracked=True),
    Verb("pretrain", "pretrain the stand-in DINOv3-architecture backbone on random spacecraft",
         "talon.train.pretrain:add_arguments", "talon.train.pretrain:run", tracked=True),
    Verb("sweep", "sweep a search space on Ray Tune (ASHA), nested MLflow runs, ablation table",
         "talon.train.sweep_cli:add_sweep_arguments", "talon.train.sweep_cli:run_sweep_command", tracked=True),
    Verb("report", "the ablation table of a sweep from its MLflow runs (markdown, CSV, plot)",
         "talon.train.sweep_cli:add_report_arguments", "talon.train.sweep_cli:run_report_command", tracked=True),
    Verb("evaluate", "a model on a dataset split: per-frame CSV, summary, plots, MLflow run",
         _evaluate_arguments, "talon.evaluate.cli:run", tracked=True),
    Verb("export", "a trained model to ONNX (and INT8), with a parity report against torch",
         "talon.export.cli:add_arguments", "talon.export.cli:run", tracked=True),
    Verb("serve", "the pose HTTP service (Ray Serve, FastAPI) for a registered model or checkpoint",
         "talon.serve.cli:add_arguments", "talon.serve.cli:run", tracked=True),
    Verb("stream", "stream a folder of frames to the service's WS /v1/stream, print each pose",
         "talon.serve.client:add_arguments", "talon.serve.client:run"),
    Verb("demo", "the main job on the embedded default (synthetic data, local work folder)", _demo_arguments, _demo,
         tracked=True),
)
"""Every verb of `talon`, in the order `talon --help` lists them."""


def build_parser() -> argparse.ArgumentParser:
    parser = OneLineParser(prog="talon", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)
    for verb in VERBS:
        p = sub.add_parser(verb.name, help=verb.help)
        verb.resolve(verb.arguments)(p)
        p.set_defaults(verb=verb)
    return parser


def _run(args: argparse.Namespace) -> int:
    """The verb, once the options every verb shares are checked: a work folder, a reachable MLflow server."""
    workdir = getattr(args, "workdir", None)
    if workdir is not None and Path(workdir).exists() and not Path(workdir).is_dir():
        raise InputError(f"--workdir {workdir}: exists and is not a folder")
    verb: Verb = args.verb
    if verb.tracked:
        from talon.tracking.runs import check_tracking_uri

        check_tracking_uri()
    return verb.resolve(verb.handler)(args)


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
