"""`research/ablation_test.py`: a sweep's test evaluations joined per row over seeds, on a real SQLite MLflow
store whose runs are written here with known figures."""

from pathlib import Path

import ablation_test as at

from talon.tracking.runs import Store, end_run, ensure_experiment, ensure_run, log_metrics, log_params, set_tags
from talon.train.report import ablation_table


def test_each_rows_test_figures_are_the_mean_and_sd_over_its_evaluated_seeds(tmp_path: Path) -> None:
    store = Store.for_workdir(tmp_path)
    exp = ensure_experiment(store, "talon")
    parent = ensure_run(store, exp, "sweep/a")
    data = str((tmp_path / "data").resolve())
    # Two rows x 3 seeds; seed 2 of the frozen row has no evaluation, and one trial an evaluation of another split.
    medians = {"none": [30.0, 50.0, None], "pre_mhsa": [10.0, 12.0, 14.0]}
    for placement, values in medians.items():
        for seed, median in enumerate(values):
            run = ensure_run(store, exp, f"{placement}-{seed}", parent_run_id=parent)
            log_params(store, run, {"model.adapter.depth": 4, "model.backbone.depth": 6,
                                    "model.adapter.placement": placement, "model.backbone.weights": "None",
                                    "sampled.train.seed": seed, "sampled.model.adapter.placement": placement})
            log_metrics(store, run, {"val/E_P": 1.0 + seed, "val/E_R_deg": 9.0, "val/E_t_norm": 0.1}, step=0)
            end_run(store, run, "FINISHED")
            for split, value in (("test", median), ("val", 99.0)):
                if value is None:
                    continue
                ev = ensure_run(store, exp, f"eval-{placement}-{seed}-{split}", parent_run_id=run)
                set_tags(store, ev, {"talon.training_run_id": run})
                log_params(store, ev, {"data": data, "split": split})
                log_metrics(store, ev, {f"test/{name}": value for name in at.TEST}, step=0)
                end_run(store, ev, "FINISHED")
    table = ablation_table(store, exp, parent)
    header, rule, *lines = at.test_table(store, table, data, "test").splitlines()
    rows = {line.split("|")[1].strip(): [c.strip() for c in line.strip("|").split("|")] for line in lines}
    assert set(rows) == {"Frozen 0 no yes random", "Pre-MHSA 4 no yes random"}
    frozen, pre = rows["Frozen 0 no yes random"], rows["Pre-MHSA 4 no yes random"]
    # (30, 50): mean 40, sample sd 14.14; (10, 12, 14): 12 and 2
    assert frozen[1] == "0, 1" and frozen[3] == "40.00 ± 14.14" and frozen[2] == "1.5000 ± 0.7071"
    assert pre[1] == "0, 1, 2" and pre[3] == "12.00 ± 2.00" and pre[5] == "12.0000 ± 2.0000"
    assert at.evaluations(store, table.rows[0].run_id, str(tmp_path / "elsewhere"), "test") == []
    assert len(at.evaluations(store, table.rows[0].run_id, None, "test")) == 1
