"""Where the served model comes from: a built-in model, an MLflow model URI or a local checkpoint folder.

`builtin:NAME` is a checkpoint folder shipped in the package (`talon/models/NAME/`, with `card.json`: the
command that trained it, its checksum and its evaluation); `talon.inference.DEFAULT_MODEL` is what `serve`,
`evaluate` and `export` use when no `--model` is given. Built-in models ship as torch checkpoints only: the
ONNX backends take the folder `talon export --model builtin:NAME` writes.

`models:/talon@champion` (or `models:/talon/3`) is resolved to one registry version first, then that version's
artifacts (the `checkpoint` folder a training run registered) are downloaded once into a cache folder keyed by
name and version, written under a temporary name and renamed, so replicas on one node share a complete copy.
Any other MLflow artifact URI (`runs:/...`, `mlflow-artifacts:/...`, `s3://...`) is downloaded the same way; a
path to an existing folder is used as it is.

The ONNX backends (`onnx`, `onnx-int8`) resolve the same URIs to an export folder (`export.json`, `talon export`)
instead: for a registry version, the export that `talon export` logged under its training run (`runs:/<run>/onnx`).
"""

from __future__ import annotations

import hashlib
import os
import shutil
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch

from talon.cli.errors import InputError
from talon.config.schema import TalonConfig
from talon.data.formats.base import KeypointModel
from talon.model.checkpoint import (
    CheckpointError,
    TrainState,
    read_config,
    read_keypoints,
    read_tracking,
    save_checkpoint,
)
from talon.model.talon import build_model

DEFAULT_CACHE = Path.home() / ".cache" / "talon" / "models"
BUILTIN = "builtin:"
MODELS_DIR = Path(__file__).parents[1] / "models"  # the shipped models, one checkpoint folder each
CARD = "card.json"  # beside a shipped model: its recipe, checksum and evaluation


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
    backend: str = "torch"

    def card(self, overrides: dict[str, Any] | None = None) -> tuple[TalonConfig, KeypointModel]:
        """The training config and keypoint model, from the checkpoint or from the export's manifest."""
        if self.backend == "torch":
            return read_config(self.folder, overrides), read_keypoints(self.folder)
        from talon.inference.manifest import read_manifest

        manifest = read_manifest(self.folder)
        return manifest.config(), manifest.keypoint_model()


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


MARKERS = {"torch": ("config.yaml", "model.pt"), "onnx": ("export.json",)}  # the files that identify a folder
EXPORT_ARTIFACT = "onnx"  # `talon export` logs the export under this artifact path of the training run


def _model_in(folder: Path, backend: str) -> Path:
    """The folder holding the backend's files (a checkpoint, or an export): `folder` itself or one level down."""
    markers = MARKERS["torch" if backend == "torch" else "onnx"]
    for candidate in (folder, *sorted(p for p in folder.iterdir() if p.is_dir())):
        if all((candidate / m).is_file() for m in markers):
            return candidate
    what = "TALON checkpoint" if backend == "torch" else "TALON export (run `talon export` first)"
    raise CheckpointError(f"{folder}: holds no {what}: no {', '.join(markers)}")


def _download(artifact_uri: str, target: Path, tracking_uri: str | None, backend: str) -> Path:
    import mlflow.artifacts
    from mlflow.exceptions import MlflowException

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
        except MlflowException as err:
            raise InputError(f"{artifact_uri}: cannot download: {err.message}") from err
        finally:
            shutil.rmtree(tmp, ignore_errors=True)
    try:
        return _model_in(target, backend)
    except CheckpointError:  # nothing usable came down (an export not made yet): cache nothing
        shutil.rmtree(target, ignore_errors=True)
        raise


def _has_export(run_id: str, tracking_uri: str | None) -> bool:
    """Whether the training run `run_id` holds the export `talon export` logs (`EXPORT_ARTIFACT`)."""
    from mlflow.exceptions import MlflowException
    from mlflow.tracking import MlflowClient

    try:
        return bool(MlflowClient(tracking_uri=tracking_uri).list_artifacts(run_id, EXPORT_ARTIFACT))
    except MlflowException as err:
        raise InputError(f"run {run_id} in {tracking_uri}: cannot list its artifacts: {err.message}") from err


def _export_run(folder: Path) -> str | None:
    from talon.inference.manifest import read_manifest

    return read_manifest(folder).source.run_id


def _folder_run(folder: Path) -> str | None:
    tracking = read_tracking(folder)
    return tracking["run_id"] if tracking else None


def builtin_models() -> list[str]:
    """The names of the shipped models (`builtin:NAME`)."""
    return sorted(p.name for p in MODELS_DIR.iterdir() if (p / CARD).is_file()) if MODELS_DIR.is_dir() else []


def _builtin(uri: str, backend: str) -> ModelSource:
    name = uri.removeprefix(BUILTIN)
    if name not in builtin_models():
        raise InputError(f"model {uri!r}: no built-in model {name!r} (built-in: {builtin_models()})")
    if backend != "torch":
        raise InputError(f"model {uri!r}: built-in models ship as torch checkpoints; for --backend {backend} "
                         f"run `talon export --model {uri} --out DIR` and pass DIR")
    return ModelSource(uri=uri, folder=MODELS_DIR / name, name=name, version=None, backend=backend)


def resolve_model(uri: str, tracking_uri: str | None = None, cache_dir: Path | None = None,
                  backend: str = "torch") -> ModelSource:
    """A local checkpoint folder (or export folder, for the ONNX backends) for `uri`; `tracking_uri` defaults to
    `MLFLOW_TRACKING_URI`."""
    if uri.startswith(BUILTIN):
        return _builtin(uri, backend)
    tracking_uri = tracking_uri or os.environ.get("MLFLOW_TRACKING_URI")
    cache = Path(cache_dir) if cache_dir else DEFAULT_CACHE
    kind = "" if backend == "torch" else f"-{EXPORT_ARTIFACT}"
    if uri.startswith("models:/"):
        name, version, source, run_id = _registry_version(uri, tracking_uri)
        if backend != "torch":
            if run_id is None or not _has_export(run_id, tracking_uri):
                raise InputError(f"model {uri!r}: this model has no ONNX export; run `talon export` first")
            source = f"runs:/{run_id}/{EXPORT_ARTIFACT}"
        key = hashlib.sha256(f"{tracking_uri}|{name}|{version}".encode()).hexdigest()[:12]
        folder = _download(source, cache / f"{name}-v{version}-{key}{kind}", tracking_uri, backend)
        return ModelSource(uri=uri, folder=folder, name=name, version=version, run_id=run_id, backend=backend)
    if Path(uri).is_dir():
        folder = _model_in(Path(uri).resolve(), backend)
        run_id = _folder_run(folder) if backend == "torch" else _export_run(folder)
        return ModelSource(uri=uri, folder=folder, name=folder.name, version=None, run_id=run_id, backend=backend)
    if "://" in uri or uri.startswith("runs:/"):
        key = hashlib.sha256(f"{tracking_uri}|{uri}".encode()).hexdigest()[:12]
        folder = _download(uri, cache / f"artifacts-{key}{kind}", tracking_uri, backend)
        if uri.startswith("runs:/"):
            run_id = uri.removeprefix("runs:/").split("/", 1)[0]
        else:
            run_id = _folder_run(folder) if backend == "torch" else _export_run(folder)
        return ModelSource(uri=uri, folder=folder, name=uri.rstrip("/").rsplit("/", 1)[-1], version=None,
                           run_id=run_id, backend=backend)
    raise InputError(f"model {uri!r}: neither a built-in model (builtin:NAME), an MLflow model URI "
                     "(models:/name@alias) nor a checkpoint folder")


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
