"""The test split's figures of a sweep repeated over seeds (`search_spaces/cpu_ablation.yaml`), per row: each
finished trial's best checkpoint evaluated on a test split (`talon evaluate --model runs:/<trial>/checkpoint
--crop gt`, an MLflow run tagged with the trial's id), joined to the rows of the sweep's table
(`talon.train.report.Table.seeded`) as the mean and sample standard deviation over each row's seeds.

    python research/ablation_test.py --workdir W --sweep cpu_ablation --evaluate --data D   # evaluate, then join
    python research/ablation_test.py --workdir W --sweep cpu_ablation                       # join what is there

`--evaluate` runs `talon evaluate` for every finished trial that has no evaluation on `--data`'s `--split` yet,
so an interrupted run resumes. The table goes to stdout and, with `--out`, to a markdown file.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
from pathlib import Path

from talon.tracking.runs import Store, find_run
from talon.train.report import DIGITS as REPORT_DIGITS
from talon.train.report import METRICS, SEED, Table, ablation_table, mean_sd, seed_list

TEST = ("E_R_deg_median", "E_R_deg", "E_P", "E_t_norm_median", "ADD_0.1d", "nearer_turn")  # test/<name>
DIGITS = (2, 2, 4, 4, 3, 3)


def evaluations(store: Store, trial_run_id: str, data: str | None, split: str) -> list:
    """The evaluation runs of a trial (tag `talon.training_run_id`), of `data` (every dataset when None) and
    `split`, newest first."""
    runs = store.client().search_runs(
        [e.experiment_id for e in store.client().search_experiments()],
        filter_string=f"tags.`talon.training_run_id` = '{trial_run_id}' and params.split = '{split}'",
        order_by=["attributes.start_time DESC"])
    return [r for r in runs if data is None or r.data.params.get("data") == str(Path(data).resolve())]


def evaluate_missing(store: Store, table: Table, workdir: Path, data: Path, split: str) -> None:
    """`talon evaluate` of each finished trial without an evaluation of `data`'s `split`."""
    todo = [r for r in table.rows if r.finished and not evaluations(store, r.run_id, str(data), split)]
    for i, row in enumerate(todo):
        print(f"[{i + 1}/{len(todo)}] evaluating {row.trial} ({row.run_id[:8]})", flush=True)
        subprocess.run([sys.executable, "-m", "talon.cli.main", "evaluate", "--model", f"runs:/{row.run_id}/checkpoint",
                        "--data", str(data), "--format", "spades", "--split", split, "--crop", "gt",
                        "--workdir", str(workdir)], check=True)


def test_table(store: Store, table: Table, data: str | None, split: str) -> str:
    """Per row of `table.seeded()` (or per finished trial when no seed varies): `mean ± sd` of each `TEST` figure
    over the trials that have an evaluation, with the validation metric beside it."""
    groups = table.seeded() or [[r] for r in table.rows if r.finished]
    names = ["row", "seeds evaluated", f"{METRICS[-1]} (best epoch)", *(f"test {m}" for m in TEST)]
    lines = ["| " + " | ".join(names) + " |", "|" + "---|" * len(names)]
    for rows in groups:
        found = [(r, evaluations(store, r.run_id, data, split)) for r in rows]
        found = [(r, runs[0].data.metrics) for r, runs in found if runs]
        if not found:
            continue
        cells = [mean_sd([m[f"test/{name}"] for _, m in found], digits) for name, digits in zip(TEST, DIGITS,
                                                                                                 strict=True)]
        val = mean_sd([r.values[METRICS[-1]] for r, _ in found], REPORT_DIGITS[METRICS[-1]])
        name = " ".join(table.group_cells(rows)) if SEED in table.varied else rows[0].trial
        lines.append("| " + " | ".join([name, seed_list([r for r, _ in found]), val, *cells]) + " |")
    return "\n".join(lines) + "\n"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--workdir", type=Path, required=True, help="the sweep's work folder (its mlflow.db)")
    parser.add_argument("--sweep", required=True, help="the sweep's name (its search space's `name`)")
    parser.add_argument("--experiment", default="talon")
    parser.add_argument("--data", type=Path, help="the dataset to evaluate on (needed with --evaluate)")
    parser.add_argument("--split", default="test")
    parser.add_argument("--evaluate", action="store_true", help="evaluate the trials that have no evaluation yet")
    parser.add_argument("--out", type=Path, help="also write the table here")
    args = parser.parse_args()
    if args.evaluate and args.data is None:
        parser.error("--evaluate: needs --data")
    store = Store.for_workdir(args.workdir)
    experiment = store.client().get_experiment_by_name(args.experiment)
    parent = find_run(store, experiment.experiment_id, f"sweep/{args.sweep}") if experiment else None
    if parent is None:
        parser.error(f"--sweep {args.sweep!r}: no sweep run of that name at {store.tracking_uri}")
    table = ablation_table(store, experiment.experiment_id, parent)
    if args.evaluate:
        evaluate_missing(store, table, args.workdir, args.data, args.split)
    text = test_table(store, table, str(args.data) if args.data else None, args.split)
    print(text)
    if args.out:
        args.out.write_text(text)


if __name__ == "__main__":
    main()
