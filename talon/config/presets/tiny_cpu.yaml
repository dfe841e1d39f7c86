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
    # standin-body2, not standin: over train.seed 0-2 its frozen rows on the embedded data reach test mean E_P
    # 2.40 (decoder-only) and 2.30 (TALON) against 2.62 and 2.56, and a probe of its frozen tokens tells the
    # target's half turn 0.64 of the time against 0.54 (results/body_standin/, results/half_turn_probe/).
    weights: builtin:standin-body2
  adapter:
    depth: 4
    # 64, not 32: on the embedded data (12 epochs, lr 1e-3, 1 worker x 4 clips) the trainable parts at 32
    # underfit, train heatmap loss 2.480 against validation 2.495; at 64, 2.406 and 2.446 (val E_P 4.29, not
    # 4.78) at the same 11-12 clips/s. A 96-channel decoder fits more (train 2.102) but generalises no better
    # (val 2.442) at 5.5 clips/s.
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
