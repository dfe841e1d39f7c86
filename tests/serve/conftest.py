"""The pose service the HTTP and stream tests share, started once for this package on the session's Ray (the
folder is a package, `__init__.py`, so that `scope="package"` ends with its last test: without one, pytest
keeps such fixtures to the end of the session, and the replicas held their CPUs through every later test): `/`
without auth from `models:/talon@champion` on the MLflow server, `/secure` with `TALON_API_TOKEN` set from the
checkpoint folder. Both serve one untrained tiny model."""

from __future__ import annotations

import shutil
import time
from collections.abc import Iterator

import numpy as np
import pytest

from talon.cluster.head import free_port
from talon.data.formats import read_dataset
from talon.inference import PoseEstimator
from talon.model.checkpoint import write_tracking
from talon.serve import pose_app
from talon.serve.options import ServeOptions
from talon.tracking.runs import Store, end_run, ensure_experiment, ensure_run, log_artifact, register_model

from .serving import MAX_FRAMES, MAX_PAYLOAD_MB, STREAM_LIMITS, TOKEN, Clip, Service, Trained


@pytest.fixture(scope="package")
def trained(mlflow_server, sharp_checkpoint, tmp_path_factory) -> Trained:
    """The untrained image-dependent tiny model (`sharp_checkpoint`), logged to a run on the MLflow server as a
    training run logs its checkpoint, and registered as `models:/talon@champion`. Serving's cost and answers
    depend on the weights only through the network, so no training is needed (a fit costs a minute here)."""
    folder = tmp_path_factory.mktemp("serve-model") / "checkpoint"
    shutil.copytree(sharp_checkpoint, folder)
    store = Store(tracking_uri=mlflow_server.uri, artifact_root=None)
    run_id = ensure_run(store, ensure_experiment(store, "talon"), "serve-model")
    write_tracking(folder, store.tracking_uri, run_id)
    log_artifact(store, run_id, folder, "checkpoint")
    version = register_model(store, run_id, "checkpoint", "talon", "champion")
    end_run(store, run_id)
    return Trained(checkpoint=folder, tracking_uri=mlflow_server.uri, version=str(version))


@pytest.fixture(scope="package")
def clip(tiny_dataset) -> Clip:
    seq = read_dataset(tiny_dataset, "spades", "train").sequences[0]
    frames = seq.frames[:MAX_FRAMES]
    return Clip(frames=[f.image.read_bytes() for f in frames], camera=seq.camera,
                boxes=np.array([f.bbox for f in frames]))


@pytest.fixture(scope="package")
def service(ray_head, trained, tmp_path_factory) -> Iterator[Service]:
    from ray import serve

    port = free_port()
    serve.start(http_options={"host": "127.0.0.1", "port": port})
    cache = str(tmp_path_factory.mktemp("model-cache"))
    common = {"max_frames": MAX_FRAMES, "max_payload_mb": MAX_PAYLOAD_MB, "max_batch_clips": 8,
              "max_ongoing_requests": 16, "cpus_per_replica": 1, "cache_dir": cache, **STREAM_LIMITS}
    try:
        serve.run(pose_app(ServeOptions(model="models:/talon@champion", tracking_uri=trained.tracking_uri, **common),
                           runtime_env={"env_vars": {"TALON_API_TOKEN": ""}}), name="talon", route_prefix="/")
        serve.run(pose_app(ServeOptions(model=str(trained.checkpoint), **common),
                           runtime_env={"env_vars": {"TALON_API_TOKEN": TOKEN}}), name="secure",
                  route_prefix="/secure")
        yield Service(url=f"http://127.0.0.1:{port}", secure=f"http://127.0.0.1:{port}/secure")
    finally:
        serve.shutdown()
        _wait_for_the_controller_to_go()


def _wait_for_the_controller_to_go(timeout: float = 120.0) -> None:
    """`serve.shutdown` returns while the controller actor may still be dying, and its replicas still hold CPUs
    that later tests' trainers need; fail here, naming it, rather than starve them."""
    import ray

    deadline = time.monotonic() + timeout
    while any(a["name"] == "SERVE_CONTROLLER_ACTOR" for a in ray.util.list_named_actors(all_namespaces=True)):
        if time.monotonic() > deadline:
            raise RuntimeError(f"Serve's controller is still alive {timeout:.0f} s after serve.shutdown()")
        time.sleep(0.5)




@pytest.fixture(scope="package")
def local(trained) -> PoseEstimator:
    return PoseEstimator.from_checkpoint(trained.checkpoint)


@pytest.fixture(scope="package")
def local_fp32(trained) -> PoseEstimator:
    """The in-process path in fp32, as an export computes (`auto` is bf16 on a CPU with AMX or AVX-512 BF16)."""
    return PoseEstimator.from_checkpoint(trained.checkpoint, {"optim.precision": "fp32"})
