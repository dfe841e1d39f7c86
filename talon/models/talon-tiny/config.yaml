model:
  backbone:
    name: standin
    embed_dim: 128
    depth: 6
    num_heads: 4
    mlp_ratio: 4.0
    patch_size: 16
    n_storage_tokens: 4
    rope_base: 100.0
    layerscale_init: 1.0e-05
    layernorm_eps: 1.0e-05
    weights: builtin:standin-body2
    trainable: false
  adapter:
    placement: pre_mhsa
    depth: 4
    bottleneck: 64
    dropout: 0.0
    alpha_init: 0.001
    temporal_kernel: 3
  decoder:
    channels: 32
    temporal_kernel: 3
    gamma_init: 0.0
    readout: peak
  dense_head: false
loss:
  kp_weight: 1.0
  kp_beta: 0.02
  hm_weight: 1.0
  hm_sigma: 2.0
  hm_sharpen: 1.5
  smooth_weight: 0.3
  smooth_on: error
  symmetric: false
  dense_weight: 1.0
  dense_frame: camera
  token:
    enabled: true
    sigma: 0.35
    tau: 0.1
    w_div: 0.05
    weight_start: 0.3
    weight_end: 0.1
    source: last
    detach_prototype: false
data:
  source: render
  image_size: 128
  clip_len: 4
  train_strides:
  - 1
  - 2
  - 3
  crop: bbox
  crop_margin: 0.15
  jitter_scale: 0.1
  jitter_shift: 0.05
  rotate_deg: 0.0
optim:
  lr: 0.001
  weight_decay: 0.05
  warmup_epochs: 1
  epochs: 24
  grad_clip: null
  lr_step: step
  decay: matrices
  precision: auto
train:
  batch_size: 2
  num_workers: 1
  use_gpu: false
  patience: 24
  seed: 0
  epochs_per_stream: 150
  loader_actors: 1
  prefetch_batches: 2
