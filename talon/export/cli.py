"""`talon export --model URI|CHECKPOINT --data DATA --out DIR [--int8]`.

1. the checkpoint's network to `DIR/model.onnx` (`talon.export.onnx`) with `DIR/export.json`;
2. parity against torch fp32 on the first `--sequences` sequences of `--data`'s `--split`: `DIR/parity.json|md`;
3. with `--int8`: `DIR/model.int8.onnx`, calibrated on the clips of `--calibration`'s `--calibration-split`,
   and its own report against torch fp32, `DIR/parity-int8.json|md` (an INT8 model that drifts says so there);
4. the folder is logged as the `onnx` artifact of the model's training run, where `--backend onnx` of
   `talon evaluate` and `talon serve` finds it for a registry URI.
Everything is written in a temporary folder beside `DIR` and renamed at the end: `DIR` is complete or absent. An
existing `DIR` is replaced only when it is an earlier export (`talon.storage.files.check_output`).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from talon.cli.errors import InputError
from talon.data.formats import FORMATS, read_dataset
from talon.inference import DEFAULT_MODEL, MODEL_HELP

COMMAND = "talon export"  # the writer named in the output folder's ledger (talon.storage.files.LEDGER)


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--model", default=DEFAULT_MODEL, help=MODEL_HELP)
    p.add_argument("--format", default="onnx", choices=("onnx",), help="export format")
    p.add_argument("--out", required=True, type=Path, help="export folder to create (an earlier export there is "
                   "replaced; a folder holding anything else is refused)")
    p.add_argument("--data", required=True, type=Path, help="dataset root for the parity check")
    p.add_argument("--data-format", default="spades", choices=FORMATS)
    p.add_argument("--split", default="val", help="split of --data for the parity check")
    p.add_argument("--sequences", type=int, default=4, help="sequences of the split the parity check runs")
    p.add_argument("--int8", action="store_true", help="also write an INT8 model (static quantization)")
    p.add_argument("--calibration", type=Path, help="dataset root of the INT8 calibration clips (default --data)")
    p.add_argument("--calibration-split", default="train")
    p.add_argument("--calibration-sequences", type=int, default=8)
    p.add_argument("--workdir", type=Path, default=Path("work"), help="holds mlflow.db and mlartifacts/")
    p.add_argument("--no-mlflow", action="store_true", help="write the folder only, log nothing to MLflow")


def _write_report(folder: Path, name: str, report: dict) -> None:
    from talon.export.parity import format_report
    from talon.storage.files import atomic_write_json, atomic_write_text

    atomic_write_json(folder / f"{name}.json", report)
    atomic_write_text(folder / f"{name}.md", format_report(report))


def run(args: argparse.Namespace) -> int:
    from talon.evaluate.job import check_keypoints
    from talon.export.onnx import export_onnx
    from talon.export.parity import parity_report, recorded_run
    from talon.export.quantize import add_int8
    from talon.inference import PoseEstimator
    from talon.inference.manifest import ARTIFACT_PATH
    from talon.inference.source import resolve_model
    from talon.storage.files import check_output, staged_output
    from talon.tracking.runs import Store, log_artifact

    for flag in ("sequences", "calibration_sequences"):
        if getattr(args, flag) < 1:
            raise InputError(f"--{flag.replace('_', '-')}: expected 1 or more, got {getattr(args, flag)}")
    out = Path(args.out).resolve()
    check_output(out, COMMAND)
    store = Store.for_workdir(args.workdir)
    source = resolve_model(args.model, store.tracking_uri)
    fp32 = {"optim.precision": "fp32"}  # the reference: torch in fp32, whatever this host would pick
    reference = PoseEstimator.from_checkpoint(source.folder, fp32)
    dataset = read_dataset(args.data, args.data_format, args.split)
    check_keypoints(reference.keypoints, dataset, args.model)
    with staged_output(out, COMMAND) as tmp:
        print(f"exporting {args.model} ({source.folder}) to ONNX", flush=True)
        export_onnx(source, tmp)
        predictions, recorder = recorded_run(reference, dataset, args.sequences)
        reports = {"parity": parity_report(predictions, recorder, PoseEstimator.load(tmp, "onnx"), dataset)}
        if args.int8:
            calibration = read_dataset(args.calibration or args.data, args.data_format, args.calibration_split)
            check_keypoints(reference.keypoints, calibration, args.model)
            _, clips = recorded_run(reference, calibration, args.calibration_sequences)
            print(f"INT8: calibrating on {len(clips.inputs)} clips of {calibration.root} "
                  f"({args.calibration_split})", flush=True)
            add_int8(tmp, clips.inputs, f"{Path(calibration.root).resolve()}:{args.calibration_split}:"
                                        f"{args.calibration_sequences} sequences")
            reports["parity-int8"] = parity_report(predictions, recorder, PoseEstimator.load(tmp, "onnx-int8"),
                                                   dataset)
        for name, report in reports.items():
            _write_report(tmp, name, report)
    for name, report in reports.items():
        kp = report["keypoints_abs_diff"]
        print(f"{name}: {report['backend']} vs torch fp32 on {report['clips']} clips: keypoints worst "
              f"{kp['max']:.2e}, median {kp['median']:.2e} (normalised)", flush=True)
    if source.run_id and not args.no_mlflow:
        log_artifact(store, source.run_id, out, ARTIFACT_PATH)
        print(f"logged as artifact '{ARTIFACT_PATH}' of run {source.run_id} in {store.tracking_uri}")
    print(json.dumps({"out": str(out), "files": sorted(p.name for p in out.iterdir())}))
    return 0
