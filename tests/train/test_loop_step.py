"""The loop's pieces that run without Ray: one optimiser step on a stream batch, and the eagerly started stream."""

from __future__ import annotations

import threading

import numpy as np
import pytest
import torch

from talon.config.schema import load_config
from talon.model.talon import build_model
from talon.train.loop import Started, optimizer_step
from talon.train.optim import build_optimizer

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


def test_started_fetches_the_first_item_in_a_thread_then_yields_everything_in_order():
    threads = []

    def items():
        threads.append(threading.current_thread())
        yield from range(3)

    started = Started(items())
    assert list(started) == [0, 1, 2]
    assert threads[0] is not threading.current_thread()


def test_started_raises_the_first_fetch_error_in_the_caller():
    def failing():
        raise ValueError("no shards")
        yield

    started = Started(failing())
    with pytest.raises(ValueError, match="no shards"):
        next(started)
    with pytest.raises(StopIteration):
        next(Started(iter(())))
