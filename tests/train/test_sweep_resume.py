"""A resumed sweep refuses trials in MLflow that trained on another dataset (in process: the check runs before Ray
Tune starts anything)."""

import pytest

from talon.cli.errors import InputError
from talon.tracking.runs import Store, ensure_experiment, ensure_run, set_tags
from talon.train.space import load_space
from talon.train.tune import Sweep, run_sweep


def test_a_resume_over_another_datasets_trials_is_refused(tiny_dataset, tmp_path, monkeypatch):
    monkeypatch.delenv("MLFLOW_TRACKING_URI", raising=False)
    workdir = tmp_path / "work"
    space_file = tmp_path / "smoke.yaml"
    space_file.write_text(f"name: smoke\nbase: tiny_cpu\ndataset: {{root: {tiny_dataset}, format: spades}}\n"
                          "param_space:\n  optim.lr: {grid: [1.0e-3]}\n")
    store = Store.for_workdir(workdir)
    experiment = ensure_experiment(store, "talon")
    parent = ensure_run(store, experiment, "sweep/smoke")
    trial = ensure_run(store, experiment, "smoke-run_trial_00000", parent_run_id=parent)
    set_tags(store, trial, {"dataset": "spades:/elsewhere/data"})  # what a trial of the other sweep recorded
    with pytest.raises(InputError, match=r"sweep 'smoke': its trials in MLflow .* trained on spades:/elsewhere/data, "
                                         rf"not spades:{tiny_dataset.resolve()}; use another --workdir"):
        run_sweep(Sweep(space=load_space(space_file), workdir=workdir, overrides={}), resume=True)
