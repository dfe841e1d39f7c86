"""The ablation table from MLflow runs (a real SQLite store): one row per trial, the backbone named."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from talon.tracking.runs import Store, end_run, ensure_experiment, ensure_run, log_metrics, log_params
from talon.train.report import ablation_table, log_report


def test_rows_name_the_backbone_and_take_the_best_epochs_metrics(tmp_path) -> None:
    store = Store.for_workdir(tmp_path)
    exp = ensure_experiment(store, "talon")
    # the MLflow UI opens it on its training runs, not in the GenAI view
    assert store.client().get_experiment(exp).tags["mlflow.experimentKind"] == "custom_model_development"
    parent = ensure_run(store, exp, "sweep/x")
    trials = {  # name: (weights, trainable, placement, val/E_P per epoch)
        "stand-in": ("builtin:standin", False, "pre_mhsa", [0.9, 0.4, 0.5]),
        "random": ("None", False, "none", [1.2, 1.1, 1.0]),
        "fine-tune": ("builtin:standin", True, "none", [0.8, 0.7, 0.75]),
    }
    for name, (weights, trainable, placement, curve) in trials.items():
        run = ensure_run(store, exp, name, parent_run_id=parent)
        log_params(store, run, {"model.backbone.weights": weights, "model.backbone.trainable": trainable,
                                "model.adapter.placement": placement, "model.adapter.depth": 4,
                                "model.backbone.depth": 6, "loss.token.enabled": True, "data.crop": "bbox"})
        for epoch, value in enumerate(curve):
            seen = {"train/frames_seen": 640.0 * (epoch + 1)} if name != "random" else {}  # one row logged none
            log_metrics(store, run, {"val/E_P": value, "val/E_R_deg": 100 * value, "val/E_t_norm": value / 10,
                                     **seen}, step=epoch)
        end_run(store, run, "FINISHED")
    table = ablation_table(store, exp, parent)
    learning = {r.trial: r.learning for r in table.rows}
    assert [v for point in learning["stand-in"] for v in point] == pytest.approx([640, 90, 1280, 40, 1920, 50])
    assert learning["random"] == []
    cells = {r.trial: dict(zip(("Trial", "Injection", "N_ad", "Token", "Crop", "Backbone", "E_t_norm", "E_R_deg",
                                "E_P", "best epoch", "epochs"), r.cells(), strict=True)) for r in table.rows}
    assert cells["stand-in"]["Backbone"] == "standin" and cells["stand-in"]["N_ad"] == "4"
    assert cells["random"]["Backbone"] == "random" and cells["random"]["Token"] == "no"  # no adapters: no L_tok
    assert cells["fine-tune"]["Backbone"] == "standin, fine-tuned"
    assert cells["fine-tune"]["Injection"] == "Full fine-tune" and cells["random"]["Injection"] == "Frozen"
    assert cells["stand-in"]["E_P"] == "0.4000" and cells["stand-in"]["E_R_deg"] == "40.00"
    assert cells["stand-in"]["best epoch"] == "1" and cells["fine-tune"]["best epoch"] == "1"
    assert "| Backbone |" in table.markdown()

    # the parent run carries the champion's best-epoch metrics (stand-in: E_P 0.4 at epoch 1) and the table
    log_report(store, parent, table, tmp_path / "report")
    client = store.client()
    assert client.get_run(parent).data.metrics == {"val/E_P": 0.4, "val/E_R_deg": 40.0, "val/E_t_norm": 0.04}
    (tmp_path / "download").mkdir()
    logged = json.loads(Path(client.download_artifacts(parent, "report/ablation.json", str(tmp_path / "download")))
                        .read_text())
    assert logged["columns"][:2] == ["run_id", "Trial"] and len(logged["data"]) == 3
    assert "report/learning_curves.png" in {a.path for a in client.list_artifacts(parent, "report")}



def test_a_setting_column_names_what_each_trial_changed_that_no_other_column_shows(tmp_path) -> None:
    store = Store.for_workdir(tmp_path)
    exp = ensure_experiment(store, "talon")
    parent = ensure_run(store, exp, "sweep/f")
    shared = {"optim.epochs": 12, "model.adapter.placement": "pre_mhsa"}
    trials = {"t0": {}, "t1": {"loss.smooth_on": "prediction"}, "t2": {"optim.lr_step": "epoch"},
              "t3": {"model.adapter.placement": "post_mhsa"}}  # the Injection column shows that one
    for name, own in trials.items():
        run = ensure_run(store, exp, name, parent_run_id=parent)
        log_params(store, run, {"model.adapter.depth": 4, "model.backbone.depth": 6, "model.backbone.weights": "None",
                                "model.adapter.placement": own.get("model.adapter.placement", "pre_mhsa"),
                                **{f"sampled.{k}": v for k, v in {**shared, **own}.items()}})
        log_metrics(store, run, {"val/E_P": 1.0, "val/E_R_deg": 90.0, "val/E_t_norm": 0.5}, step=0)
        end_run(store, run, "FINISHED")
    table = ablation_table(store, exp, parent)
    header, rule, *lines = table.markdown().splitlines()
    names = [c.strip() for c in header.strip("|").split("|")]
    assert names[5:8] == ["Backbone", "Setting", "E_t_norm"]
    settings = {line.split("|")[1].strip(): line.split("|")[7].strip() for line in lines}
    assert settings == {"t0": "-", "t1": "loss.smooth_on=prediction", "t2": "optim.lr_step=epoch", "t3": "-"}
    assert table.csv().splitlines()[0].split(",")[6:8] == ["Backbone", "Setting"]


def test_rows_repeated_over_seeds_get_a_table_of_means_and_standard_deviations(tmp_path) -> None:
    store = Store.for_workdir(tmp_path)
    exp = ensure_experiment(store, "talon")
    parent = ensure_run(store, exp, "sweep/s")
    # Three rows x 3 seeds; each trial's best val/E_P is its seed's value. Two rows differ only in a setting no
    # fixed column shows (optim.lr), and one trial of the frozen row was stopped: it is left out.
    best = {("none", "1e-3"): [1.0, 1.2, 1.4], ("pre_mhsa", "1e-3"): [0.4, 0.5, 0.6],
            ("pre_mhsa", "3e-3"): [0.2, 0.3, 0.4]}
    for (placement, lr), values in best.items():
        for seed, value in enumerate(values):
            run = ensure_run(store, exp, f"{placement}-{lr}-{seed}", parent_run_id=parent)
            log_params(store, run, {"model.adapter.depth": 4, "model.backbone.depth": 6, "data.crop": "bbox",
                                    "model.backbone.weights": "builtin:standin", "loss.token.enabled": True,
                                    "model.adapter.placement": placement, "sampled.train.seed": seed,
                                    "sampled.model.adapter.placement": placement, "sampled.optim.lr": lr})
            for epoch, e_p in enumerate([value + 0.5, value]):
                log_metrics(store, run, {"val/E_P": e_p, "val/E_R_deg": 100 * e_p, "val/E_t_norm": e_p / 10,
                                         "train/frames_seen": 640.0 * (epoch + 1)}, step=epoch)
            end_run(store, run, "FINISHED")
    stopped = ensure_run(store, exp, "none-1e-3-3", parent_run_id=parent)
    log_params(store, stopped, {"model.adapter.depth": 4, "model.backbone.depth": 6, "data.crop": "bbox",
                                "model.backbone.weights": "builtin:standin", "model.adapter.placement": "none",
                                "sampled.train.seed": 3, "sampled.model.adapter.placement": "none",
                                "sampled.optim.lr": "1e-3"})
    log_metrics(store, stopped, {"val/E_P": 9.0, "val/E_R_deg": 900.0, "val/E_t_norm": 0.9}, step=0)
    end_run(store, stopped, "KILLED")
    table = ablation_table(store, exp, parent)
    assert {r.trial: table.setting(r) for r in table.rows}["none-1e-3-2"] == "optim.lr=1e-3, train.seed=2"
    header, rule, *lines = table.seed_markdown().splitlines()
    assert [c.strip() for c in header.strip("|").split("|")] == [
        "Injection", "N_ad", "Token", "Crop", "Backbone", "Setting", "seeds", "E_t_norm", "E_R_deg", "E_P"]
    cells = {(line.split("|")[1].strip(), line.split("|")[6].strip()): [c.strip() for c in line.strip("|").split("|")]
             for line in lines}
    assert set(cells) == {("Frozen", "optim.lr=1e-3"), ("Pre-MHSA", "optim.lr=1e-3"), ("Pre-MHSA", "optim.lr=3e-3")}
    # mean and sample sd of (1.0, 1.2, 1.4): 1.2 and 0.2; of (0.4, 0.5, 0.6): 0.5 and 0.1; of (0.2, 0.3, 0.4): 0.3
    assert cells["Frozen", "optim.lr=1e-3"][6:] == ["0, 1, 2", "0.1200 ± 0.0200", "120.00 ± 20.00", "1.2000 ± 0.2000"]
    assert cells["Pre-MHSA", "optim.lr=1e-3"][6:] == ["0, 1, 2", "0.0500 ± 0.0100", "50.00 ± 10.00", "0.5000 ± 0.1000"]
    assert cells["Pre-MHSA", "optim.lr=3e-3"][9] == "0.3000 ± 0.1000"
    files = log_report(store, parent, table, tmp_path / "report")
    assert files["seeds"].read_text() == table.seed_markdown() and files["learning"].stat().st_size > 0
    assert "report/ablation_seeds.md" in {a.path for a in store.client().list_artifacts(parent, "report")}
