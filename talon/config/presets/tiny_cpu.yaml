# The CPU preset (tests, the main job, CPU sweeps): TALON on the stand-in backbone that `talon pretrain` made
# on random spacecraft (talon/backbones/standin-body2.pth: a 6-block, 128-wide ViT of the DINOv3 architecture,
# patch 16; standin.pth trained 2 more epochs with body-frame normals beside its box corners, see its recipe
# standin-body2.json), frozen, with 4 pre-MHSA adapters (4 of 6 blocks, as 8 of 12 in the paper), 128-px crops,
# T = 4.
# Not the paper's model and not DINOv3's weights (none can be downloaded here); `model.backbone.weights: null`
# gives the same architecture randomly initialised.
model:
  backbone:
    name: standin
    embed_dim: 128
    depth: 6
    num_heads: 4
    # standin-body2, not standin: better frozen rows and frozen tokens (docs/results.md, "Measurements behind defaults").
    weights: builtin:standin-body2
  adapter:
    depth: 4
    # 64, not 32: 32 underfits at the same speed (docs/results.md, "Measurements behind defaults").
    bottleneck: 64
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
  # One Ray Data stream, one loader actor pool, for the whole fit (the default 10 epochs start a second at epoch
  # 10 of the main job's 12).
  epochs_per_stream: 150
