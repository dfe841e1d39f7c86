"""INT8 post-training static quantization of an exported fp32 file, with onnxruntime's own quantizer.

Activation ranges come from calibration clips: the exact model inputs of a `talon evaluate --crop gt` pass
over a dataset (recorded by `talon.export.parity.Recorder`), so the ranges are those the network meets in use.
Only products with a weight are quantized (`MatMul`, `Conv`, `Gemm` whose second input is a stored tensor):
the attention's activation-by-activation products, softmax, LayerNorm and DSNT stay in fp32, and so does the
decoder's last convolution (the heatmap logits, whose rounding would move the soft-argmax keypoints directly).
QDQ format, per-channel weights, unsigned 8-bit activations and signed 8-bit weights (the u8s8 kernels of
onnxruntime's CPU provider), MinMax calibration, and weights in 7 bits (`reduce_range`): without VNNI, the u8s8
kernels add pairs of products in 16 bits, which saturate with full-range weights. Measured on the CPU preset
(AMD EPYC, AVX2, no VNNI; 30 calibration clips): median keypoint drift 0.039 normalised with 8-bit weights,
0.004 with 7-bit ones.
"""

from __future__ import annotations

import tempfile
from collections.abc import Iterator, Sequence
from pathlib import Path

import numpy as np

QUANTIZED_OPS = ("MatMul", "Conv", "Gemm")


class _Clips:
    """onnxruntime's `CalibrationDataReader` protocol over recorded clips `(N_i, T, 3, S, S)`."""

    def __init__(self, name: str, clips: Sequence[np.ndarray]) -> None:
        self.name = name
        self._it: Iterator[np.ndarray] = iter(clips)

    def get_next(self) -> dict[str, np.ndarray] | None:
        clip = next(self._it, None)
        return None if clip is None else {self.name: clip}


def weight_products(model_path: Path) -> list[str]:
    """Names of the graph's weight products (see above), in graph order, without the last convolution."""
    import onnx

    graph = onnx.load(str(model_path), load_external_data=False).graph
    stored = {t.name for t in graph.initializer}
    nodes = [n for n in graph.node if n.op_type in QUANTIZED_OPS and len(n.input) > 1 and n.input[1] in stored]
    last_conv = next((n.name for n in reversed(nodes) if n.op_type == "Conv"), None)
    return [n.name for n in nodes if n.name != last_conv]


def quantize_int8(fp32: Path, out: Path, clips: Sequence[np.ndarray], input_name: str = "clip") -> Path:
    """Write the INT8 model of `fp32` to `out`, calibrated on `clips`; returns `out`."""
    from onnxruntime.quantization import CalibrationDataReader, QuantFormat, QuantType, quantize_static
    from onnxruntime.quantization.shape_inference import quant_pre_process

    if not clips:
        raise ValueError("quantize_int8: no calibration clips")

    class Reader(_Clips, CalibrationDataReader):
        pass

    with tempfile.TemporaryDirectory(dir=out.parent) as tmp:
        prepared = Path(tmp) / "prepared.onnx"
        quant_pre_process(str(fp32), str(prepared), skip_symbolic_shape=True)
        quantize_static(str(prepared), str(out), Reader(input_name, clips), quant_format=QuantFormat.QDQ,
                        op_types_to_quantize=list(QUANTIZED_OPS), nodes_to_quantize=weight_products(prepared),
                        per_channel=True, reduce_range=True,
                        activation_type=QuantType.QUInt8, weight_type=QuantType.QInt8,
                        calibration_providers=["CPUExecutionProvider"])
    return out


def add_int8(folder: Path, clips: Sequence[np.ndarray], calibration: str) -> Path:
    """Quantize the fp32 file of export `folder` on `clips` and record the INT8 file in its manifest, with
    `calibration` saying where the clips came from; returns the INT8 file."""
    from talon.inference.manifest import FP32_FILE, INT8_FILE, FileEntry, read_manifest, write_manifest
    from talon.storage.files import file_sha256

    out = quantize_int8(Path(folder) / FP32_FILE, Path(folder) / INT8_FILE, clips)
    manifest = read_manifest(folder)
    entry = FileEntry(file=INT8_FILE, sha256=file_sha256(out), calibration=calibration)
    write_manifest(folder, manifest.model_copy(update={"files": {**manifest.files, "int8": entry}}))
    return out
