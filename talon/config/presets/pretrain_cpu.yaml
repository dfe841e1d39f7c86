# Pretraining the stand-in foundation backbone (`talon pretrain`) on random spacecraft, on 2 CPU cores.
# The backbone is a 6-block, 128-wide ViT of the DINOv3 architecture (patch 16, 4 heads, 1.29 M parameters),
# trained whole (no adapters) to find the 8 corners of each random craft's box, up to the box's symmetries
# (`loss.symmetric`: a box's corners cannot be named from the box alone; named, the loss's minimiser is their
# mean, the crop centre, and a 1,200-step probe learned exactly that). Size chosen by the step's time
# (docs/results.md, "Measurements behind defaults").
model:
  backbone:
    name: standin
    embed_dim: 128
    depth: 6
    num_heads: 4
    # LayerScale starts at 1, not DINOv3's 1e-5: trained from scratch, 6 blocks need no damping, and at 1e-5
    # every block starts as the identity.
    layerscale_init: 1.0
    trainable: true
  adapter:
    placement: none
  decoder:
    # 32: a wider decoder, thrown away after pretraining, would take most of the step (docs/results.md, "Measurements behind defaults").
    channels: 32
loss:
  symmetric: true
  smooth_weight: 0.0
  token:
    enabled: false
data:
  # Every training clip a new random craft, rendered at crop size (`talon.data.render_source`): no fixed set to
  # memorise; validation stays the dataset's fixed split.
  source: render
  image_size: 128
  clip_len: 2
  train_strides: [1, 2, 3]
optim:
  lr: 1.0e-3
  warmup_epochs: 1
  epochs: 6
  grad_clip: 1.0
train:
  batch_size: 8
  num_workers: 1
  use_gpu: false
  patience: 100
