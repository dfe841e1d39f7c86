"""The paper's ablation table (`tab:ablation`) built from a sweep's MLflow runs, as markdown and CSV, a plot of
the sweep metric per epoch for every trial, and learning curves: validation E_R against the frames trained on
(`train/frames_seen`), one line per trial, so that rows of different speeds compare at equal data.

Each row is one trial (a child run of the sweep's parent run): Injection, N_ad, Token, Crop and Backbone (the
weights file's name or `random`, with `fine-tuned` when the backbone trains) from its params, then `E_t_norm`,
`E_R_deg`, `E_P` at the trial's best epoch by the sweep metric (what its best checkpoint holds). When the
trials also differ in settings those columns do not show (`search_spaces/fidelity.yaml` flips one switch per
row), a Setting column after Backbone lists each trial's own values of them (its `sampled.<key>` params).

When the trials repeat rows over seeds (`train.seed` varies, `search_spaces/cpu_ablation.yaml`), the report also
has the table over seeds (`ablation_seeds.md`): one line per row, the mean and sample standard deviation of each
metric over its seeds; and the learning curves are then one line per row, the mean over its seeds at each epoch
(frames seen and E_R), with the seeds' range shaded.
"""

from __future__ import annotations

import csv
import io
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np

from talon.config.schema import load_config
from talon.model.adapter import adapted_blocks
from talon.storage.files import atomic_write_text, check_output, staged_output
from talon.tracking.plots import save_figure
from talon.tracking.runs import Store, children, log_artifact, log_metrics

INJECTION = {"pre_mhsa": "Pre-MHSA", "post_mhsa": "Post-MHSA", "none": "Frozen"}
FINE_TUNE = "Full fine-tune"  # no adapters, every backbone weight trained
COLUMNS = ("Trial", "Injection", "N_ad", "Token", "Crop", "Backbone", "E_t_norm", "E_R_deg", "E_P", "best epoch",
           "epochs")
METRICS = ("val/E_t_norm", "val/E_R_deg", "val/E_P")
DIGITS = {"val/E_t_norm": 4, "val/E_R_deg": 2, "val/E_P": 4}  # decimals each metric is shown with
LEARNING = ("train/frames_seen", "val/E_R_deg")  # a learning curve's x and y
# The settings the fixed columns already show.
SHOWN = frozenset({"model.adapter.placement", "model.adapter.depth", "model.backbone.depth", "loss.token.enabled",
                   "data.crop", "model.backbone.weights", "model.backbone.trainable"})
COMMAND = "talon report"  # the writer named in the report folder's ledger (talon.storage.files.LEDGER), sweeps' too
FLAG = "--workdir"  # the report folder is <workdir>/reports/<sweep>
SAMPLED = "sampled."  # the prefix of a trial's own settings among its params (talon.train.tune)
SETTING_AT = COLUMNS.index("Backbone") + 1  # where the Setting column goes, when there is one
SEED = "train.seed"  # the setting a row is repeated over


@dataclass(frozen=True)
class Row:
    run_id: str
    trial: str
    injection: str
    n_ad: int
    token: bool
    crop: bool
    backbone: str
    values: dict[str, float]
    best_epoch: int
    epochs: int
    curve: list[tuple[int, float]]
    learning: list[tuple[float, float]]  # (frames seen, val/E_R_deg) per epoch that logged both
    finished: bool
    overrides: dict[str, str]  # the trial's own settings: dotted key -> value as logged

    def cells(self) -> list[str]:
        mark = {True: "yes", False: "no"}
        return [self.trial, self.injection, str(self.n_ad), mark[self.token], mark[self.crop], self.backbone,
                *(f"{self.values[m]:.{DIGITS[m]}f}" for m in METRICS), str(self.best_epoch), str(self.epochs)]


@dataclass(frozen=True)
class Table:
    metric: str
    mode: str
    rows: list[Row]

    def best_row(self) -> Row | None:
        """The best trial that finished (and so logged its checkpoint); stopped or failed trials are not."""
        done = [r for r in self.rows if r.finished]
        if not done:
            return None
        pick = min if self.mode == "min" else max
        return pick(done, key=lambda r: r.values[self.metric])

    def best_run_id(self) -> str | None:
        best = self.best_row()
        return best.run_id if best else None

    @cached_property
    def varied(self) -> tuple[str, ...]:
        """The settings, other than those the fixed columns show, whose value is not the same in every trial (a
        trial without one differs from a trial with it): what the Setting column lists; none, no such column."""
        keys = sorted({k for r in self.rows for k in r.overrides} - SHOWN)
        return tuple(k for k in keys if len({r.overrides.get(k) for r in self.rows}) > 1)

    def names(self) -> list[str]:
        """The column names: COLUMNS, with Setting after Backbone when the trials vary in other settings."""
        return [*COLUMNS[:SETTING_AT], *(["Setting"] if self.varied else []), *COLUMNS[SETTING_AT:]]

    def setting(self, row: Row, skip: tuple[str, ...] = ()) -> str:
        """`row`'s own values of the varied settings but `skip`, `key=value, ...`; `-` where it keeps every
        default."""
        return ", ".join(f"{k}={row.overrides[k]}" for k in self.varied if k in row.overrides and k not in skip) or "-"

    def seeded(self) -> list[list[Row]]:
        """The finished rows repeated over `SEED`, grouped by all their own settings but it, in the table's order;
        empty when no seed varies. Unfinished trials (stopped, failed) are left out, as from `best_row`."""
        if SEED not in self.varied:
            return []
        groups: dict[tuple[tuple[str, str], ...], list[Row]] = {}
        for r in self.rows:
            if r.finished:
                groups.setdefault(tuple(sorted((k, v) for k, v in r.overrides.items() if k != SEED)), []).append(r)
        return list(groups.values())

    def group_cells(self, rows: list[Row]) -> list[str]:
        """The cells that name a group of `seeded`: Injection to Backbone, and Setting but the seed when other
        settings vary too."""
        first = rows[0]
        return [*first.cells()[1:SETTING_AT], *([self.setting(first, (SEED,))] if len(self.varied) > 1 else [])]

    def seed_markdown(self) -> str:
        """The table over seeds: per row, `mean ± sd` of each metric over its seeds (the sd of one seed: `-`)."""
        names = [*COLUMNS[1:SETTING_AT], *(["Setting"] if len(self.varied) > 1 else []), "seeds",
                 *(m.removeprefix("val/") for m in METRICS)]
        lines = ["| " + " | ".join(names) + " |", "|" + "---|" * len(names)]
        for rows in self.seeded():
            stats = [mean_sd([r.values[m] for r in rows], DIGITS[m]) for m in METRICS]
            lines.append("| " + " | ".join([*self.group_cells(rows), seed_list(rows), *stats]) + " |")
        return "\n".join(lines) + "\n"

    def cells(self, row: Row) -> list[str]:
        cells = row.cells()
        return [*cells[:SETTING_AT], *([self.setting(row)] if self.varied else []), *cells[SETTING_AT:]]

    def columns(self) -> dict[str, list[str]]:
        """The table as columns (`run_id` first), for `mlflow.log_table`."""
        rows = [self.cells(r) for r in self.rows]
        return {"run_id": [r.run_id for r in self.rows],
                **{name: [cells[i] for cells in rows] for i, name in enumerate(self.names())}}

    def markdown(self) -> str:
        names = self.names()
        lines = ["| " + " | ".join(names) + " |", "|" + "---|" * len(names)]
        lines += ["| " + " | ".join(self.cells(r)) + " |" for r in self.rows]
        return "\n".join(lines) + "\n"

    def csv(self) -> str:
        buf = io.StringIO()
        writer = csv.writer(buf)
        writer.writerow(["run_id", *self.names()])
        writer.writerows([r.run_id, *self.cells(r)] for r in self.rows)
        return buf.getvalue()


def seed_list(rows: list[Row]) -> str:
    """The seeds of a group of rows (`Table.seeded`), `0, 1, 2`."""
    return ", ".join(sorted(r.overrides.get(SEED, "-") for r in rows))


def mean_sd(values: list[float], digits: int) -> str:
    """`mean ± sd` (sample standard deviation) to `digits` decimals; `-` for the sd of a single value."""
    mean = float(np.mean(values))
    sd = f"{float(np.std(values, ddof=1)):.{digits}f}" if len(values) > 1 else "-"
    return f"{mean:.{digits}f} ± {sd}"


def _row(store: Store, run, metric: str, mode: str) -> Row | None:
    client = store.client()
    history = client.get_metric_history(run.info.run_id, metric)
    if not history:
        return None
    pick = min if mode == "min" else max
    best = pick(history, key=lambda m: m.value)
    histories = {key: client.get_metric_history(run.info.run_id, key) for key in {*METRICS, *LEARNING}}
    values = {}
    for key in METRICS:
        at = [m.value for m in histories[key] if m.step == best.step]
        values[key] = at[-1] if at else float("nan")
    values[metric] = best.value
    x, y = ({m.step: m.value for m in histories[key]} for key in LEARNING)
    learning = [(x[step], y[step]) for step in sorted(x.keys() & y.keys())]
    p = run.data.params
    placement = p.get("model.adapter.placement", "pre_mhsa")
    cfg = load_config(None, {"model.adapter.placement": placement, "model.adapter.depth": int(p["model.adapter.depth"]),
                             "model.backbone.depth": int(p["model.backbone.depth"])})
    n_ad = len(adapted_blocks(cfg.model.backbone, cfg.model.adapter))
    weights = p.get("model.backbone.weights", "None")
    backbone = "random" if weights == "None" else Path(weights.removeprefix("builtin:")).stem
    injection = INJECTION.get(placement, placement)
    if p.get("model.backbone.trainable") == "True":
        backbone += ", fine-tuned"
        injection = FINE_TUNE if placement == "none" else injection
    return Row(run_id=run.info.run_id, trial=run.info.run_name, injection=injection,
               n_ad=n_ad, token=p.get("loss.token.enabled") == "True" and n_ad > 0,
               crop=p.get("data.crop", "bbox") == "bbox", backbone=backbone, values=values, best_epoch=best.step,
               epochs=len(history), curve=sorted((m.step, m.value) for m in history), learning=learning,
               finished=run.info.status == "FINISHED",
               overrides={k.removeprefix(SAMPLED): v for k, v in p.items() if k.startswith(SAMPLED)})


def ablation_table(store: Store, experiment_id: str, parent_run_id: str, metric: str = "val/E_P",
                   mode: str = "min") -> Table:
    """One row per child run of `parent_run_id` that reported `metric`, in the paper's row order."""
    runs = children(store, experiment_id, parent_run_id)
    rows = [r for r in (_row(store, run, metric, mode) for run in runs) if r is not None]
    order = list(INJECTION.values())[::-1]
    rows.sort(key=lambda r: (order.index(r.injection) if r.injection in order else 9, r.n_ad, r.token, r.crop,
                             r.trial))
    return Table(metric=metric, mode=mode, rows=rows)


def _label(table: Table, r: Row, seeds: int | None = None) -> str:
    """A plot's name for trial `r`, or with `seeds` for the group of that many seeds it stands for."""
    setting = table.setting(r, (SEED,) if seeds else ())
    return (f"{r.injection} L={r.n_ad} tok={'y' if r.token else 'n'} crop={'y' if r.crop else 'n'} {r.backbone}"
            f"{' ' + setting if table.varied and setting != '-' else ''}"
            f" ({f'{seeds} seeds' if seeds else r.trial[-5:]})")


def _lines_plot(lines: list[tuple[str, list[tuple[float, float]]]], path: Path, title: str, xlabel: str,
                ylabel: str, bands: list[tuple[list[float], list[float]]] | None = None) -> Path:
    """One line per `(label, points)`; rows whose labels coincide each keep their own line; `bands`, one
    `(low, high)` per line, shade a range of y about it. The legend goes under the axes, which it would cover
    with a sweep's long labels."""
    fig, ax = plt.subplots(figsize=(7.5, 4 + 0.16 * len(lines)), layout="constrained")
    for i, (label, points) in enumerate(lines):
        xs, ys = zip(*points, strict=True)
        (line,) = ax.plot(xs, ys, marker="o", label=label)
        if bands is not None:
            ax.fill_between(xs, *bands[i], color=line.get_color(), alpha=0.15, linewidth=0)
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    ax.grid(alpha=0.3)
    fig.legend(fontsize=7, loc="outside lower center")
    return save_figure(fig, path)


def curves_plot(table: Table, path: Path, title: str) -> Path:
    """The sweep metric per epoch, one line per trial."""
    return _lines_plot([(_label(table, r), r.curve) for r in table.rows], path, title, "epoch", table.metric)


def learning_plot(table: Table, path: Path) -> Path:
    """Validation E_R against the frames trained on, one line per trial that logged both; over seeds
    (`Table.seeded`), one line per row: the mean over its seeds at each epoch all of them reached, shaded
    between the seeds' lowest and highest E_R."""
    title, xlabel = "validation E_R against frames seen", "frames seen (all workers)"
    groups = table.seeded()
    if not groups:
        lines = [(_label(table, r), r.learning) for r in table.rows if r.learning]
        return _lines_plot(lines, path, title, xlabel, LEARNING[1])
    lines, bands = [], []
    for rows in groups:
        epochs = min(len(r.learning) for r in rows)
        if epochs == 0:
            continue
        points = np.array([r.learning[:epochs] for r in rows])  # (seeds, epochs, 2): frames seen, E_R
        lines.append((_label(table, rows[0], len(rows)), [tuple(p) for p in points.mean(0).tolist()]))
        bands.append((points[..., 1].min(0).tolist(), points[..., 1].max(0).tolist()))
    return _lines_plot(lines, path, f"{title}, mean over seeds", xlabel, LEARNING[1], bands)


def log_report(store: Store, parent_run_id: str, table: Table, folder: Path) -> dict[str, Path]:
    """Write `ablation.md`, `ablation.csv`, `ablation_seeds.md` (over seeds), `curves.png` and
    `learning_curves.png` (when the trials logged frames seen) into `folder` and log them to the parent run,
    with the table as an MLflow table (`report/ablation.json`, shown in the UI's artifact view) and the
    champion's best-epoch metrics as the parent's own, so that the runs table shows the sweep's result on its
    row. The folder is written whole and replaces only an earlier report
    (`check_report_folder`)."""
    folder = Path(folder)
    with staged_output(folder, COMMAND, flag=FLAG) as tmp:
        written = {"md": atomic_write_text(tmp / "ablation.md", table.markdown()),
                   "csv": atomic_write_text(tmp / "ablation.csv", table.csv())}
        if table.seeded():
            written["seeds"] = atomic_write_text(tmp / "ablation_seeds.md", table.seed_markdown())
        if table.rows:
            written["png"] = curves_plot(table, tmp / "curves.png", f"{table.metric} per epoch")
        if any(r.learning for r in table.rows):
            written["learning"] = learning_plot(table, tmp / "learning_curves.png")
    files = {kind: folder / path.name for kind, path in written.items()}
    for path in files.values():
        log_artifact(store, parent_run_id, path, "report")
    if table.rows:
        store.client().log_table(parent_run_id, table.columns(), "report/ablation.json")
    best = table.best_row()
    if best is not None:
        log_metrics(store, parent_run_id, best.values, step=best.best_epoch)
    return files


def check_report_folder(folder: Path) -> None:
    """Refuse (`InputError`, naming the first foreign entry) a report folder that holds anything but an earlier
    report, before a sweep or report starts rather than at its end."""
    check_output(folder, COMMAND, flag=FLAG)
