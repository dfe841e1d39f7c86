"""Pure, batched pose geometry: rotations, camera projection, crops, PnP and the paper's metrics."""
