"""`SharedNetwork`: calls from many threads run on one model thread, batched, and each caller gets what its own
call gives; sessions pushing through it answer as sessions on the bare network do."""

from __future__ import annotations

import threading
import time
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import pytest
import torch
from torch.utils._python_dispatch import TorchDispatchMode

from talon.data.formats import read_dataset
from talon.data.formats.base import read_image_rgb
from talon.inference import PoseEstimator, TorchNetwork
from talon.inference.online import OnlineSession
from talon.serve.deployment import replica_network
from talon.serve.options import ServeOptions
from talon.serve.shared_network import SharedNetwork

HOLD_S = 0.2  # how long the gated first pass is held after the others queue behind it


class GatedNetwork(TorchNetwork):
    """The real network, whose first prefix call waits for `release`: calls submitted meanwhile queue up."""

    def __init__(self, network: TorchNetwork) -> None:
        super().__init__(network.model, network.precision)
        self.release, self.started = threading.Event(), threading.Event()
        self.prefix_rows: list[int] = []

    def prefix(self, x: np.ndarray) -> torch.Tensor:
        if not self.prefix_rows:
            self.started.set()
            self.release.wait(30)
        self.prefix_rows.append(len(x))
        return super().prefix(x)


@pytest.fixture(scope="module")
def estimator(sharp_checkpoint) -> PoseEstimator:
    return PoseEstimator.from_checkpoint(sharp_checkpoint)


def _clips(n: int, estimator: PoseEstimator, seed: int) -> list[np.ndarray]:
    rng = np.random.default_rng(seed)
    shape = (1, estimator.clip_len, estimator.size, estimator.size, 3)
    return [estimator.model_input(rng.integers(0, 256, shape, dtype=np.uint8)) for _ in range(n)]


def test_waiting_calls_run_as_one_batch_and_each_caller_gets_its_own_rows(estimator):
    gated = GatedNetwork(estimator.network)
    shared = SharedNetwork(lambda: PoseEstimator(gated, estimator.cfg, estimator.keypoints))
    first, *rest = _clips(7, estimator, seed=0)
    with ThreadPoolExecutor(7) as pool:
        head = pool.submit(shared.prefix, first)
        assert gated.started.wait(30)
        tail = [pool.submit(shared.prefix, x) for x in rest]
        while shared.calls.qsize() < len(rest):  # all six are queued behind the gated call
            time.sleep(0.01)
        time.sleep(HOLD_S)
        gated.release.set()
        got = [head.result(30)] + [f.result(30) for f in tail]
    assert gated.prefix_rows == [1, 6]  # the gated call alone, then the six that waited, together
    assert (shared.batches, shared.served) == (2, 7)
    assert len(shared.pass_seconds["prefix"]) == 2  # one time per pass, not per caller
    assert shared.pass_seconds["prefix"][0] >= HOLD_S  # the gated pass, timed around the network's own call
    assert set(shared.pass_ms()) == {"prefix"}  # only the kinds that ran
    for x, tokens in zip([first, *rest], got, strict=True):
        torch.testing.assert_close(tokens, estimator.network.prefix(x), atol=1e-5, rtol=1e-5)
        out = shared.suffix(tokens)
        want = estimator.network.suffix(tokens)
        np.testing.assert_allclose(out.coords, want.coords, atol=1e-5)
        np.testing.assert_allclose(out.confidence, want.confidence, atol=1e-5)


def test_a_failing_call_raises_in_its_caller_and_the_thread_serves_on(estimator):
    shared = SharedNetwork(lambda: estimator)
    with pytest.raises(ValueError, match=r"clip: expected \(B, T, 3, H, W\)"):
        shared.prefix(np.zeros((1, 2, 3, 5), np.float32))  # not a clip: the model's own error, in the caller
    x = _clips(1, estimator, seed=1)[0]
    np.testing.assert_allclose(shared(x).coords, estimator.network(x).coords, atol=1e-5)


def test_a_bad_call_fails_alone_among_the_calls_waiting_with_it(estimator):
    gated = GatedNetwork(estimator.network)
    shared = SharedNetwork(lambda: PoseEstimator(gated, estimator.cfg, estimator.keypoints))
    x = _clips(1, estimator, seed=3)[0]
    frame = estimator.network.prefix(x[:, :1])  # (1, 1, L, D)
    window = [frame] * estimator.clip_len
    with ThreadPoolExecutor(3) as pool:
        head = pool.submit(shared.prefix, x)
        assert gated.started.wait(30)
        good = pool.submit(shared.suffix, window)
        bad = pool.submit(shared.suffix, [frame, frame[:, :, :-1]])  # frames that cannot be joined
        while shared.calls.qsize() < 2:  # both wait behind the gated call, to be taken together
            time.sleep(0.01)
        gated.release.set()
        head.result(30)
        with pytest.raises(RuntimeError, match="Sizes of tensors must match"):
            bad.result(30)
        out = good.result(30)
    want = estimator.network.suffix(torch.cat(window, dim=1))
    np.testing.assert_allclose(out.coords, want.coords, atol=1e-5)
    assert shared.served == 2 and shared._thread.is_alive()  # the gated prefix and the good suffix


class RecordOps(TorchDispatchMode):
    """Every torch operation dispatched on the thread that entered it (torch's dispatch modes are per thread)."""

    def __init__(self) -> None:
        super().__init__()
        self.ops: list[str] = []

    def __torch_dispatch__(self, func, types, args=(), kwargs=None):
        self.ops.append(str(func))
        return func(*args, **(kwargs or {}))


def test_the_model_loads_on_the_model_thread_and_a_failed_load_raises_in_the_constructor(sharp_checkpoint):
    loaded_on: list[str] = []

    def load() -> PoseEstimator:
        loaded_on.append(threading.current_thread().name)
        return PoseEstimator.from_checkpoint(sharp_checkpoint)

    with RecordOps() as here:
        shared = SharedNetwork(load)
    assert loaded_on == ["talon-shared-network"]
    assert here.ops == []  # loading the checkpoint ran its torch operations on the model thread, none here
    assert shared.estimator.network is shared and shared.splits

    def broken() -> PoseEstimator:
        raise FileNotFoundError("no checkpoint here")

    with pytest.raises(FileNotFoundError, match="no checkpoint here"):
        SharedNetwork(broken)


def test_a_replica_loads_its_model_on_its_model_thread(sharp_checkpoint):
    with RecordOps() as here:
        shared = replica_network(ServeOptions(model=str(sharp_checkpoint)), sharp_checkpoint)
    assert here.ops == []
    assert shared.estimator.network is shared and shared.backend == "torch"


def test_a_session_pushing_through_the_shared_network_runs_no_torch_operation_of_its_own(estimator, tiny_dataset):
    """All of a stream's tensor work runs on the model thread (the cached frames' tokens are joined there): a
    second thread with parallel torch work of its own slows the model thread's passes (shared_network's
    docstring)."""
    seq = read_dataset(tiny_dataset, "spades", "train").sequences[0]
    images = [read_image_rgb(f.image, seq.camera) for f in seq.frames[:6]]
    boxes = [np.array(f.bbox) for f in seq.frames[:6]]
    shared = SharedNetwork(lambda: estimator)
    session, alone = OnlineSession(shared.estimator, seq.camera), OnlineSession(estimator, seq.camera)
    for image, box in zip(images, boxes, strict=True):  # past T frames: the cached window is full
        with RecordOps() as here:
            got = session.push(image, box).pose.keypoints_px
        assert here.ops == []
        np.testing.assert_allclose(got, alone.push(image, box).pose.keypoints_px, atol=1e-3)
    assert shared.served == 2 * len(images)  # a prefix and a suffix per frame, all on the model thread


class WholeOnly:
    """A backend that does not split (as an ONNX export): the whole network only."""

    backend, precision, splits = "onnx", "fp32", False

    def __init__(self, network: TorchNetwork) -> None:
        self.network = network

    def __call__(self, x: np.ndarray):
        return self.network(x)


def test_a_backend_that_does_not_split_serves_whole_calls_and_refuses_parts(estimator):
    shared = SharedNetwork(lambda: PoseEstimator(WholeOnly(estimator.network), estimator.cfg, estimator.keypoints))
    x = _clips(1, estimator, seed=2)[0]
    with pytest.raises(AttributeError, match="prefix"):
        shared.prefix(x)
    np.testing.assert_allclose(shared(x).coords, estimator.network(x).coords, atol=1e-5)
    assert (shared.batches, shared.served) == (1, 1)


def test_concurrent_sessions_on_the_shared_network_answer_as_alone(estimator, tiny_dataset):
    seq = read_dataset(tiny_dataset, "spades", "train").sequences[0]
    images = [read_image_rgb(f.image, seq.camera) for f in seq.frames[:6]]
    boxes = [np.array(f.bbox) for f in seq.frames[:6]]
    shared = SharedNetwork(lambda: estimator).estimator

    def run(on: PoseEstimator) -> np.ndarray:
        session = OnlineSession(on, seq.camera)
        return np.stack([session.push(image, box).pose.keypoints_px for image, box in zip(images, boxes, strict=True)])

    alone = run(estimator)
    with ThreadPoolExecutor(4) as pool:
        together = list(pool.map(run, [shared] * 4))
    for keypoints in together:
        np.testing.assert_allclose(keypoints, alone, atol=1e-3)
    assert shared.network.served == 4 * 6 * 2  # a prefix and a suffix per frame of each session
