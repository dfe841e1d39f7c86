"""`export.json`: what an export folder holds and what its network expects, written beside `model.onnx` by
`talon.export` and read by the ONNX backend.

It carries everything the ONNX backend needs to run the file through `talon.inference` with no checkpoint: the
clip length T and crop side S, the keypoint model, the input normalisation, the training config (crop mode and
margin), the source model and the backbone's checksum, and each file's sha256 (a file that changed after the
export is refused).
"""

from __future__ import annotations

from pathlib import Path
from typing import Literal

from pydantic import Field

from talon.cli.errors import InputError
from talon.config.schema import TalonConfig, from_yaml_text
from talon.config.settings import Count, Settings, validated
from talon.data.formats.base import KeypointModel
from talon.storage.files import atomic_write_json, read_json

MANIFEST = "export.json"
ARTIFACT_PATH = "onnx"  # where an export lands among the artifacts of the model version's training run
FP32_FILE, INT8_FILE = "model.onnx", "model.int8.onnx"


class ExportError(InputError):
    """An export folder or file that cannot be used: missing, corrupt, or not the network it claims to be."""


class Keypoints(Settings):
    names: tuple[str, ...]
    points_3d: tuple[tuple[float, float, float], ...] = Field(description="metres, body frame")
    diameter: float = Field(gt=0)


class InputSpec(Settings):
    name: str = "clip"
    layout: str = "B,T,3,S,S"
    dtype: str = "float32"
    channels: str = "RGB"
    range: tuple[float, float] = (0.0, 1.0)


class Source(Settings):
    uri: str
    name: str
    version: str | None
    run_id: str | None


class Backbone(Settings):
    name: str
    weights: str | None
    sha256: str | None
    random_seed: int | None


class FileEntry(Settings):
    file: str
    sha256: str
    calibration: str | None = None  # INT8 only: the data its activation ranges came from


class ExportManifest(Settings):
    """Contents of `export.json` (`format` 1)."""

    format: Literal[1] = 1
    clip_len: Count
    image_size: Count
    opset: Count
    input: InputSpec = InputSpec()
    outputs: tuple[str, ...] = ("coords", "confidence")
    keypoints: Keypoints
    source: Source
    backbone: Backbone
    files: dict[Literal["fp32", "int8"], FileEntry]
    torch_version: str
    config_yaml: str

    def config(self) -> TalonConfig:
        return from_yaml_text(self.config_yaml, f"{MANIFEST}: config_yaml")

    def keypoint_model(self) -> KeypointModel:
        import numpy as np

        return KeypointModel(points=np.asarray(self.keypoints.points_3d, np.float64), names=self.keypoints.names,
                             diameter=self.keypoints.diameter)


def write_manifest(folder: Path, manifest: ExportManifest) -> Path:
    return atomic_write_json(Path(folder) / MANIFEST, manifest.model_dump(mode="json"))


def read_manifest(folder: Path) -> ExportManifest:
    """The validated manifest of an export folder; `ExportError` naming the file and the problem otherwise."""
    path = Path(folder) / MANIFEST
    if not path.is_file():
        raise ExportError(f"{folder}: not an export folder (no {MANIFEST}; make one with `talon export`)")
    return validated(ExportManifest, read_json(path, ExportError, "export manifest"), str(path))
