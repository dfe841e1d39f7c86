"""`talon export`: the trained network as an ONNX file (and an INT8 variant) for inference outside PyTorch.

The file is the whole network, backbone to DSNT: clip `(B, T, 3, S, S)` float32 RGB in [0, 1] -> normalised
keypoints `(B, T, K, 2)` and confidences `(B, T, K)`. PnP stays outside, in OpenCV, as in `talon.inference`,
which runs an export through its ONNX backend (`talon.inference.onnx_backend`) with the same crops, windows and
PnP as torch. The folder's format, `export.json`, is `talon.inference.manifest`: this package writes it.
"""
