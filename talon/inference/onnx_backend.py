"""The ONNX backend of the pose pipeline: an export folder run in onnxruntime's CPU provider.

Loading checks the folder before anything runs: the manifest validates, the file's sha256 is the recorded one
(a truncated or replaced file is refused), and the graph's input and outputs have the manifest's T, S and
number of keypoints (an export of another model put in this folder is refused).
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from talon.config.schema import TalonConfig
from talon.data.formats.base import KeypointModel
from talon.inference.manifest import ExportError, ExportManifest, read_manifest
from talon.inference.network import ModelOutput
from talon.storage.files import file_sha256


class OnnxNetwork:
    """An exported file in an onnxruntime session; `backend` is `onnx` or `onnx-int8`, `precision` `fp32` or
    `int8`. One graph: it does not split into prefix and suffix, so a stream runs it whole on every window."""

    splits = False

    def __init__(self, path: Path, manifest: ExportManifest, int8: bool, threads: int | None = None) -> None:
        import onnxruntime as ort

        self.path = Path(path)
        self.precision = "int8" if int8 else "fp32"
        self.backend = "onnx-int8" if int8 else "onnx"
        options = ort.SessionOptions()
        options.intra_op_num_threads = threads or int(os.environ.get("OMP_NUM_THREADS", "0") or 0)
        try:
            self.session = ort.InferenceSession(str(self.path), options, providers=["CPUExecutionProvider"])
        except Exception as err:  # onnxruntime raises its own exception types for unreadable graphs
            raise ExportError(f"{self.path}: onnxruntime cannot load it: {err}") from err
        self._check_signature(manifest)

    def _check_signature(self, m: ExportManifest) -> None:
        """The graph's shapes against the manifest: input `(batch, T, 3, S, S)`, outputs `(batch, T, K, 2)` and
        `(batch, T, K)`."""
        inputs, outputs = self.session.get_inputs(), self.session.get_outputs()
        k = len(m.keypoints.names)
        want = {"input": [m.clip_len, 3, m.image_size, m.image_size], "coords": [m.clip_len, k, 2],
                "confidence": [m.clip_len, k]}
        got = {"input": inputs[0].shape[1:] if len(inputs) == 1 else None,
               "coords": outputs[0].shape[1:] if len(outputs) == 2 else None,
               "confidence": outputs[1].shape[1:] if len(outputs) == 2 else None}
        for name, shape in want.items():
            if got[name] != shape:
                raise ExportError(f"{self.path}: the graph's {name} has shape {got[name]} after the batch axis, "
                                  f"but {m.__class__.__name__} says {shape} (T={m.clip_len}, S={m.image_size}, "
                                  f"K={k}): the file is not this export's network")
        self.input_name = inputs[0].name

    def __call__(self, x: np.ndarray) -> ModelOutput:
        coords, confidence = self.session.run(None, {self.input_name: np.ascontiguousarray(x, np.float32)})
        return ModelOutput(coords=coords, confidence=confidence)


def load_export(folder: Path, int8: bool = False, threads: int | None = None
                ) -> tuple[OnnxNetwork, TalonConfig, KeypointModel]:
    """The network, training config and keypoint model of an export folder (`int8`: its quantized file)."""
    manifest = read_manifest(folder)
    variant = "int8" if int8 else "fp32"
    entry = manifest.files.get(variant)
    if entry is None:
        raise ExportError(f"{folder}: the export has no {variant} file (export with --int8 for one)")
    path = Path(folder) / entry.file
    if not path.is_file():
        raise ExportError(f"{path}: missing ({variant} file of the export in {folder})")
    if file_sha256(path) != entry.sha256:
        raise ExportError(f"{path}: sha256 differs from the one in {folder}/export.json: the file is corrupt "
                          "or was replaced after the export")
    return OnnxNetwork(path, manifest, int8, threads), manifest.config(), manifest.keypoint_model()
