"""Where the served model comes from: an MLflow model URI or a local checkpoint folder.

`models:/talon@champion` (or `models:/talon/3`) is resolved to one registry version first, then that version's
artifacts (the `checkpoint` folder a training run registered) are downloaded once into a cache folder keyed by
name and version, written under a temporary name and renamed, so replicas on one node share a complete copy.
Any other MLflow artifact URI (`runs:/...`, `mlflow-artifacts:/...`, `s3://...`) is downloaded the same way; a
path to an existing folder is used as it is.
"""

from __future__ import annotations

import hashlib
import os
import shutil
import tempfile
from dataclasses import dataclass
from pathlib import Path

import torch

from talon.config import TalonConfig
from talon.data.formats.base import KeypointModel
from talon.errors import InputError
from talon.model.talon import build_model
from talon.train.checkpoint import CheckpointError, TrainState, read_tracking, save_checkpoint

DEFAULT_CACHE = Path.home() / ".cache" / "talon" / "models"


@dataclass(frozen=True)
class ModelSource:
    """The checkpoint `folder` of `uri`, with the registry `name` and `version` (None outside the registry) and
    the MLflow `run_id` that trained it (from the registry version, a `runs:/` URI or the folder's
    `tracking.json`; None when unknown)."""

    uri: str
    folder: Path
    name: str
    version: str | None
    run_id: str | None = None


def _registry_version(uri: str, tracking_uri: str | None) -> tuple[str, str, str, str | None]:
    """`models:/name@alias` or `models:/name/version` -> (name, version, the version's artifact URI, its run)."""
    from mlflow.exceptions import MlflowException
    from mlflow.tracking import MlflowClient

    ref = uri.removeprefix("models:/").strip("/")
    client = MlflowClient(tracking_uri=tracking_uri, registry_uri=tracking_uri)
    try:
        if "@" in ref:
            name, alias = ref.split("@", 1)
            version = str(client.get_model_version_by_alias(name, alias).version)
        else:
            name, _, version = ref.partition("/")
            if not version.isdigit():
                raise InputError(f"model {uri!r}: expected models:/<name>@<alias> or models:/<name>/<version>")
        run_id = client.get_model_version(name, version).run_id or None
        # The version's own source URI: `models:/` downloads would consult the process-wide registry URI.
        return name, version, client.get_model_version_download_uri(name, version), run_id
    except MlflowException as err:
        raise InputError(f"model {uri!r} in the registry of {tracking_uri}: {err.message}") from err


def _checkpoint_in(folder: Path) -> Path:
    """The folder holding `config.yaml` and `model.pt`: `folder` itself or one level down."""
    for candidate in (folder, *sorted(p for p in folder.iterdir() if p.is_dir())):
        if (candidate / "config.yaml").is_file() and (candidate / "model.pt").is_file():
            return candidate
    raise CheckpointError(f"{folder}: the downloaded artifacts hold no TALON checkpoint (config.yaml, model.pt)")


def _download(artifact_uri: str, target: Path, tracking_uri: str | None) -> Path:
    import mlflow.artifacts

    if not target.is_dir():
        target.parent.mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(dir=target.parent, prefix=f".{target.name}."))
        try:
            mlflow.artifacts.download_artifacts(artifact_uri=artifact_uri, dst_path=str(tmp),
                                                tracking_uri=tracking_uri, registry_uri=tracking_uri)
            os.replace(tmp, target)
        except OSError:
            if not target.is_dir():  # another replica renamed its complete copy first: use that one
                raise
        finally:
            shutil.rmtree(tmp, ignore_errors=True)
    return _checkpoint_in(target)


def _folder_run(folder: Path) -> str | None:
    tracking = read_tracking(folder)
    return tracking["run_id"] if tracking else None


def resolve_model(uri: str, tracking_uri: str | None = None, cache_dir: Path | None = None) -> ModelSource:
    """A local checkpoint folder for `uri`; `tracking_uri` defaults to `MLFLOW_TRACKING_URI`."""
    tracking_uri = tracking_uri or os.environ.get("MLFLOW_TRACKING_URI")
    cache = Path(cache_dir) if cache_dir else DEFAULT_CACHE
    if uri.startswith("models:/"):
        name, version, source, run_id = _registry_version(uri, tracking_uri)
        key = hashlib.sha256(f"{tracking_uri}|{name}|{version}".encode()).hexdigest()[:12]
        folder = _download(source, cache / f"{name}-v{version}-{key}", tracking_uri)
        return ModelSource(uri=uri, folder=folder, name=name, version=version, run_id=run_id)
    if Path(uri).is_dir():
        folder = _checkpoint_in(Path(uri).resolve())
        return ModelSource(uri=uri, folder=folder, name=folder.name, version=None, run_id=_folder_run(folder))
    if "://" in uri or uri.startswith("runs:/"):
        key = hashlib.sha256(f"{tracking_uri}|{uri}".encode()).hexdigest()[:12]
        folder = _download(uri, cache / f"artifacts-{key}", tracking_uri)
        run_id = uri.removeprefix("runs:/").split("/", 1)[0] if uri.startswith("runs:/") else _folder_run(folder)
        return ModelSource(uri=uri, folder=folder, name=uri.rstrip("/").rsplit("/", 1)[-1], version=None,
                           run_id=run_id)
    raise InputError(f"model {uri!r}: neither an MLflow model URI (models:/name@alias) nor a checkpoint folder")


def random_init_checkpoint(folder: Path, cfg: TalonConfig, keypoints: KeypointModel, seed: int = 0) -> Path:
    """A checkpoint folder of a randomly initialised (untrained) model, for benchmarks and tests: the cost of
    serving depends on the architecture, not on the weights."""
    torch.manual_seed(seed)
    model = build_model(cfg.model, len(keypoints.names), seed=seed)
    params = [p for p in model.parameters() if p.requires_grad] or [torch.nn.Parameter(torch.zeros(1))]
    optimizer = torch.optim.AdamW(params)
    scheduler = torch.optim.lr_scheduler.LambdaLR(optimizer, lambda _: 1.0)
    return save_checkpoint(Path(folder), model, optimizer, scheduler, TrainState(), cfg, keypoints,
                           [{"cpu": torch.get_rng_state()}])
