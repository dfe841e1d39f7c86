"""How an interrupted fit ends its MLflow run (`talon.train.driver.close_interrupted_run`), in process on an SQLite
store; a real failing fit is in tests/train/test_training.py, a real SIGTERM in tests/test_errors.py."""

import signal

import pytest

from talon.cli.signals import Stopped
from talon.tracking.runs import Store, ensure_experiment, ensure_run
from talon.train.driver import close_interrupted_run


@pytest.fixture(scope="module")
def store(tmp_path_factory) -> Store:
    """One SQLite store for the module: its schema takes seconds to create."""
    with pytest.MonkeyPatch.context() as mp:
        mp.delenv("MLFLOW_TRACKING_URI", raising=False)
        return Store.for_workdir(tmp_path_factory.mktemp("tracking"))


@pytest.mark.parametrize(("stop", "stopped", "status"), [
    (RuntimeError("a worker died"), False, "FAILED"),
    (Stopped(signal.SIGTERM), False, "KILLED"),
    (KeyboardInterrupt(), False, "KILLED"),
    # Tune stopped the trial first: its trainer's failure is the stop's doing, and Tune's side writes the status
    (RuntimeError("a worker died"), True, "RUNNING"),
    (Stopped(signal.SIGTERM), True, "RUNNING"),
], ids=["error", "sigterm", "ctrl-c", "error-after-a-stop", "sigterm-after-a-stop"])
def test_an_interrupted_fit_ends_its_run_by_what_stopped_it(store, request, stop, stopped, status):
    run_id = ensure_run(store, ensure_experiment(store, "talon"), request.node.callspec.id)
    close_interrupted_run(store, run_id, stop, stopped=stopped)
    assert store.client().get_run(run_id).info.status == status
