"""`talon export`: the trained network as an ONNX file (and an INT8 variant) for inference outside PyTorch.

The file is the whole network, backbone to DSNT: clip `(B, T, 3, S, S)` float32 RGB in [0, 1] -> normalised
keypoints `(B, T, K, 2)` and confidences `(B, T, K)`. PnP stays outside, in OpenCV, as in `talon.inference`,
which runs an export through `talon.export.runtime.OnnxNetwork` with the same crops, windows and PnP as torch.
"""

BACKENDS = ("torch", "onnx", "onnx-int8")  # `--backend`: the checkpoint in torch, or its exported fp32 / INT8 file
