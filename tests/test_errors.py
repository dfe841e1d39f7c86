"""Command-line error handling and stopping: input errors exit 2 with one line, bugs keep their traceback, and
SIGTERM stops a long command cleanly with nothing half-written."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from talon.cli.errors import InputError, reporting_input_errors

TALON = str(Path(sys.executable).parent / "talon")


def test_an_input_error_is_one_line_and_exit_2(capsys):
    def bad() -> int:
        raise InputError("--data /nowhere: no such dataset")

    assert reporting_input_errors("talon x", bad) == 2
    assert capsys.readouterr().err == "talon x: error: --data /nowhere: no such dataset\n"


def test_a_bug_surfaces_with_its_traceback():
    def bug() -> int:
        raise ValueError("operands could not be broadcast together")  # what numpy raises: not the user's fault

    with pytest.raises(ValueError, match="broadcast"):
        reporting_input_errors("talon x", bug)


@pytest.mark.parametrize("workers", ["1", "2"])
def test_sigterm_stops_a_long_command_with_status_143_and_no_partial_output(tmp_path, workers):
    """In process and with a pool of renderers: a pool that rendered its queued sequences before stopping would
    take minutes here, past the 15 s the test waits."""
    out = tmp_path / "data"
    proc = subprocess.Popen([TALON, "synth", "--out", str(out), "--sequences", "500", "--frames", "20", "--workers",
                             workers, "--width", "320", "--height", "180"], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 120
    while not list(tmp_path.glob(".data.*.partial/train")) and time.monotonic() < deadline:
        time.sleep(0.2)
    assert proc.poll() is None, proc.communicate()
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=15)
    assert proc.returncode == 128 + signal.SIGTERM
    assert err.strip().endswith("talon synth: stopped (SIGTERM)") and "Traceback" not in err
    assert not out.exists() and not list(tmp_path.iterdir())  # no temporary folder left behind


def test_sigterm_stops_a_training_run_its_ray_and_marks_the_run_killed(tmp_path):
    """`talon train` blocks in Ray Train's `ray.get`, where Ray drops the exception a SIGTERM handler raises: the
    run must stop anyway, with its local Ray, and say so in MLflow."""
    from talon.tracking.runs import Store

    work = tmp_path / "work"
    env = {k: v for k, v in os.environ.items() if k != "RAY_ADDRESS"}  # its own local Ray, started by the command
    proc = subprocess.Popen([TALON, "train", "--smoke-test", "--workdir", str(work), "--run-name", "stopped",
                             "optim.epochs=200"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env,
                            start_new_session=True)
    deadline = time.monotonic() + 300
    while not (work / "ray_results" / "stopped").exists() and time.monotonic() < deadline:  # the trainer runs
        time.sleep(0.5)
    time.sleep(5)
    assert proc.poll() is None, proc.communicate()
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=90)
    assert proc.returncode == 128 + signal.SIGTERM, err[-3000:]
    assert "talon train: stopped (SIGTERM)" in err.splitlines(), err[-3000:]  # Ray's log lines may follow it
    deadline = time.monotonic() + 30
    while time.monotonic() < deadline:  # every process the command started (Ray's included) is gone
        try:
            os.killpg(proc.pid, 0)
        except ProcessLookupError:
            break
        time.sleep(0.5)
    else:
        survivors = subprocess.run(["ps", "-o", "pid,cmd", "-g", str(proc.pid)], capture_output=True, text=True)
        pytest.fail(f"processes of the stopped command still run:\n{survivors.stdout}")
    client = Store.for_workdir(work).client()
    (run,) = client.search_runs([e.experiment_id for e in client.search_experiments()])
    assert run.info.status == "KILLED"
