"""The one pose pipeline (crops, clip windows, the network, PnP) and its backends: torch for a checkpoint,
onnxruntime for an export folder. `talon.export` writes what the ONNX backend reads; nothing here imports it.

    network.py        the backend contract: `Network`, `SplitNetwork`, `ModelOutput`
    torch_backend.py  `TorchNetwork`: a checkpoint's model on a device, in a precision
    onnx_backend.py   `OnnxNetwork`, `load_export`: an export folder in onnxruntime, checked against its manifest
    manifest.py       `export.json`, the export folder's format
    pipeline.py       `PoseEstimator`: frames + camera (+ boxes) -> poses, the same for every backend
    online.py         one frame in, its pose out, from the causal window of the last `T` frames
    source.py         `resolve_model`: an MLflow model URI or a checkpoint folder -> a local model folder

The names below are imported from their modules on first use, so that `BACKENDS` (read by the command line
and the Serve options) loads neither torch nor the pipeline.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

BACKENDS = ("torch", "onnx", "onnx-int8")  # `--backend`: the checkpoint in torch, or its exported fp32 / INT8 file
DEFAULT_MODEL = "builtin:talon-tiny"  # the shipped champion (`talon.inference.source`), used when no model is given
MODEL_HELP = (f"builtin:NAME (default {DEFAULT_MODEL}, shipped), models:/<name>@<alias>, models:/<name>/<version>, "
              "an MLflow artifact URI (runs:/ID/checkpoint) or a checkpoint folder")

_HOMES = {"ModelOutput": "network", "Network": "network", "SplitNetwork": "network", "Tokens": "network",
          "join_tokens": "network", "PoseEstimate": "pipeline", "PoseEstimator": "pipeline", "add_time": "pipeline",
          "TorchNetwork": "torch_backend"}

if TYPE_CHECKING:
    from talon.inference.network import ModelOutput, Network, SplitNetwork, Tokens, join_tokens
    from talon.inference.pipeline import PoseEstimate, PoseEstimator, add_time
    from talon.inference.torch_backend import TorchNetwork

__all__ = ["BACKENDS", "DEFAULT_MODEL", "MODEL_HELP", "ModelOutput", "Network", "PoseEstimate", "PoseEstimator",
           "SplitNetwork", "Tokens", "TorchNetwork", "add_time", "join_tokens"]


def __getattr__(name: str) -> Any:
    if name not in _HOMES:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    return getattr(importlib.import_module(f"{__name__}.{_HOMES[name]}"), name)
