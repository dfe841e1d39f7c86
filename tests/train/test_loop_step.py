"""The loop's pieces that run without Ray: one optimiser step on a stream batch, the prefetching validation loader."""

from __future__ import annotations

import threading

import numpy as np
import pytest
import torch

from talon.config.schema import load_config
from talon.model.checkpoint import TrainState
from talon.model.talon import build_model
from talon.train.loop import Prefetched, early_stopping
from talon.train.optim import build_optimizer
from talon.train.step import optimizer_step

K = 5


def _batch(b: int, t: int, s: int) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(0)
    image = rng.integers(0, 256, (b, t, s, s, 3), dtype=np.uint8)
    image.flags.writeable = False  # as Ray Data hands it out
    return {"image": image, "keypoints": rng.uniform(-0.8, 0.8, (b, t, K, 2)).astype(np.float32),
            "visibility": np.ones((b, t, K), bool)}


def test_one_step_updates_the_trainable_weights_only():
    cfg = load_config("tiny_cpu", {"model.backbone.weights": None, "model.backbone.depth": 2,
                                   "model.adapter.depth": 1, "data.image_size": 32})
    torch.manual_seed(0)
    model = build_model(cfg.model, K).train()
    optimizer = build_optimizer(model, cfg.optim)
    before = {k: v.clone() for k, v in model.state_dict().items()}
    terms, applied = optimizer_step(model, model, optimizer, _batch(2, 4, 32), cfg, 0.3, None, "fp32",
                                    torch.device("cpu"))
    assert applied and torch.isfinite(terms.total) and terms.tok > 0
    changed = {k for k, v in model.state_dict().items() if not torch.equal(v, before[k])}
    assert changed and all(k.startswith(("adapters.", "decoder.")) for k in changed)


def test_prefetched_produces_in_a_thread_and_yields_everything_in_order():
    threads = []

    def items():
        for i in range(5):
            threads.append(threading.current_thread())
            yield i

    prefetched = Prefetched(items(), depth=2)
    assert list(prefetched) == [0, 1, 2, 3, 4]
    assert threads and all(t is not threading.current_thread() for t in threads)


def test_prefetched_raises_the_producers_error_in_its_place_and_stays_raising():
    def failing():
        yield 1
        raise ValueError("no shards")

    prefetched = Prefetched(failing())
    assert next(prefetched) == 1
    for _ in range(2):
        with pytest.raises(ValueError, match="no shards"):
            next(prefetched)
    with pytest.raises(StopIteration):
        next(Prefetched(iter(())))


def test_patience_counts_epochs_without_a_strictly_lower_loss_and_stops_at_the_limit():
    """Patience 2 over validation losses 1.0, 0.5, 0.5 (equal is no improvement), 0.6: the best stays 0.5 from
    epoch 1, epochs 2 and 3 do not improve on it, so the run stops after epoch 3, and not before."""
    state = TrainState()
    seen = [(early_stopping(state, loss, 2), state.bad_epochs, state.stopped_early) for loss in (1.0, 0.5, 0.5, 0.6)]
    assert seen == [(1.0, 0, False), (0.5, 0, False), (0.5, 1, False), (0.5, 2, True)]
    early_stopping(state, 0.4, 2)  # a resumed run that improves again trains on
    assert (state.best_val_loss_hm, state.bad_epochs, state.stopped_early) == (0.4, 0, False)
