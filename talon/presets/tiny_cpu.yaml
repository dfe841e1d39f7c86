# A tiny randomly initialised model on small crops: trains in minutes on 2 CPUs (tests, demo, smoke sweeps).
# Not the paper's model: the backbone is a 4-block, 64-wide ViT of the DINOv3 architecture with random weights.
model:
  backbone:
    name: tiny
    embed_dim: 64
    depth: 4
    num_heads: 2
  adapter:
    depth: 2
    bottleneck: 16
    dropout: 0.0
  decoder:
    channels: 32
data:
  image_size: 128
  clip_len: 4
  train_strides: [1, 2, 3]
optim:
  epochs: 8
  warmup_epochs: 1
train:
  batch_size: 2
  num_workers: 1
  use_gpu: false
  patience: 15
