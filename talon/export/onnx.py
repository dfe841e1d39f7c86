"""Export a trained TALON model to ONNX with torch's exporter (`torch.onnx.export(dynamo=True)`).

T and S are fixed by the checkpoint (the adapters' temporal convolutions and the token grid are built for
them); the batch axis is dynamic. The weights are stored inside the one file (no `.data` beside it), so its
sha256 in the manifest covers the whole network. The network is exported in fp32: onnxruntime's CPU provider has no bf16
kernels worth using, and INT8 comes from `talon.export.quantize` on this fp32 file.
"""

from __future__ import annotations

from pathlib import Path

import torch
from torch import Tensor, nn

from talon.config.schema import dump_yaml
from talon.inference.manifest import FP32_FILE, Backbone, ExportManifest, FileEntry, Keypoints, Source, write_manifest
from talon.inference.source import ModelSource
from talon.model.checkpoint import load_model
from talon.model.talon import TalonModel
from talon.storage.files import file_sha256

OPSET = 20
MAX_BATCH = 1024  # the exporter wants a bound on the dynamic batch axis; far above any Serve batch


class KeypointNetwork(nn.Module):
    """`TalonModel` with tensor outputs only: clip `(B, T, 3, S, S)` -> coords `(B, T, K, 2)` (the read-out
    keypoints, `TalonOutput.keypoints`), confidence `(B, T, K)` (the export's graph outputs)."""

    def __init__(self, model: TalonModel) -> None:
        super().__init__()
        self.model = model

    def forward(self, clip: Tensor) -> tuple[Tensor, Tensor]:
        out = self.model(clip)
        return out.keypoints, out.confidence


def export_onnx(source: ModelSource, out: Path, overrides: dict | None = None) -> ExportManifest:
    """Write `out/model.onnx` and `out/export.json` for the checkpoint of `source`; returns the manifest."""
    model, cfg, keypoints = load_model(source.folder, overrides)
    clip = torch.rand(2, cfg.data.clip_len, 3, cfg.data.image_size, cfg.data.image_size)
    batch = torch.export.Dim("batch", min=1, max=MAX_BATCH)
    path = Path(out) / FP32_FILE
    torch.onnx.export(KeypointNetwork(model).eval(), (clip,), str(path), input_names=["clip"],
                      output_names=["coords", "confidence"], dynamic_shapes={"clip": {0: batch}}, dynamo=True,
                      opset_version=OPSET, optimize=True, external_data=False, verbose=False)
    identity = model.backbone_identity()
    manifest = ExportManifest(
        clip_len=cfg.data.clip_len, image_size=cfg.data.image_size, opset=OPSET,
        keypoints=Keypoints(names=keypoints.names, points_3d=tuple(map(tuple, keypoints.points.tolist())),
                            diameter=keypoints.diameter),
        source=Source(uri=source.uri, name=source.name, version=source.version, run_id=source.run_id),
        backbone=Backbone(name=cfg.model.backbone.name, **identity),
        files={"fp32": FileEntry(file=FP32_FILE, sha256=file_sha256(path))},
        torch_version=torch.__version__, config_yaml=dump_yaml(cfg))
    write_manifest(out, manifest)
    return manifest
