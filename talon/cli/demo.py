"""The main job on the embedded default, as a new user would run it against a cluster:

1. generate the synthetic dataset (reused when complete), print each split's summary, write contact sheets;
2. start a local Ray head (dashboard on loopback);
3. `ray job submit --working-dir . -- python ray_jobs/sweep.py --space SMOKE --resume` from the clone's root
   (SMOKE: the packaged smoke space, `talon.train.sweep_cli.SMOKE_SPACE`): two tiny trials, ASHA, nested MLflow
   runs in the SQLite store of the work folder, the ablation table printed. `--resume`: a rerun in the same work
   folder finishes a sweep that a stop (Ctrl-C, SIGTERM) interrupted, keeping its finished trials (failed ones
   train again); one whose trials trained on other data is refused;
4. stop the head;
5. `talon evaluate` the sweep's champion (`models:/talon@champion`) on the test split: per-frame CSV, summary,
   trajectory / keypoint / error plots in `<workdir>/evaluations/champion-test`, an MLflow evaluation run.
"""

from __future__ import annotations

from importlib import resources
from pathlib import Path

from talon.cli.errors import InputError
from talon.cluster.head import local_head, submit
from talon.data.embedded import DEMO, SMOKE, ensure_synthetic
from talon.data.formats import read_dataset
from talon.data.preview import contact_sheet
from talon.data.summary import format_summary, summarize_dataset
from talon.train.sweep_cli import SMOKE_SPACE

ENTRY = Path("ray_jobs") / "sweep.py"  # the job's entry script, in the working directory the job is given
SPLITS = ("train", "val", "test")


def run_demo(workdir: Path, smoke_test: bool = False, fmt: str = "spades") -> int:
    workdir = Path(workdir).resolve()
    clone = Path.cwd()
    if not (clone / ENTRY).is_file():
        raise InputError(f"no {ENTRY} in {clone}: run the demo from the TALON clone's root")
    root = ensure_synthetic(workdir, SMOKE if smoke_test else DEMO, fmt=fmt)
    for split in SPLITS:
        ds = read_dataset(root, fmt, split)
        print(format_summary(summarize_dataset(ds)))
        print(f"  preview: {contact_sheet(ds, workdir / 'previews' / f'{split}.png')}")
    with resources.as_file(SMOKE_SPACE) as space, local_head() as head:
        entrypoint = ["python", str(ENTRY), "--space", str(space), "--workdir", str(workdir), "--resume",
                      *(["--smoke-test"] if smoke_test else [])]
        print(f"local Ray head: dashboard {head.dashboard}; submitting {' '.join(entrypoint)}", flush=True)
        status = submit(head.dashboard, clone, entrypoint)
    if status != 0:
        return status
    from talon.evaluate.cli import main as evaluate_main

    evaluate = ["--model", "models:/talon@champion", "--data", str(root), "--format", fmt, "--split",
                "test", "--workdir", str(workdir), "--out", str(workdir / "evaluations" / "champion-test")]
    print(f"\ntalon evaluate {' '.join(evaluate)}", flush=True)
    return evaluate_main(evaluate, prog="talon evaluate", actors=0)
