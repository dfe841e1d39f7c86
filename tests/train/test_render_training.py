"""The CPU preset trained on clips rendered on the fly (`data.source=render`) through the real loop (Ray Train,
Ray Data, MLflow), against the reference run on the shards of the same dataset."""

import math

import pytest
from runs import reference_job

from talon.train.driver import fit, start_tracking

pytestmark = pytest.mark.integration


def test_the_cpu_preset_trains_on_clips_rendered_on_the_fly(reference_run, tiny_dataset, tmp_path):
    """Same job, same seeds, only the training source differs: the epochs take as many steps, validation reads the
    same fixed shard split (as many frames), and the training losses differ from the shards' run because every
    training clip is another, newly rendered sequence."""
    job = reference_job(tmp_path, tiny_dataset, "render", "data.source=render")
    outcome = fit(job, *start_tracking(job))
    assert [row["epoch"] for row in outcome.history] == [0, 1]
    assert outcome.store.client().get_run(outcome.run_id).data.params["data.source"] == "render"
    for row, ref in zip(outcome.history, reference_run.history, strict=True):
        assert math.isfinite(row["train/loss"]) and row["train/nonfinite_steps"] == 0
        assert row["val/frames"] == ref["val/frames"]
        assert abs(row["train/loss"] - ref["train/loss"]) > 1e-3 * abs(ref["train/loss"])
