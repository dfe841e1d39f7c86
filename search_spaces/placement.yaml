# Adapter placement x depth on SPADES with ViT-B/16 (9 trials). Point dataset.root and the weights at your files.
name: placement
base: vitb16_paper
dataset: {root: /mnt/talon/data/spades, format: spades}
overrides:
  model.backbone.weights: /mnt/talon/weights/dinov3_vitb16_pretrain_lvd1689m.pth
metric: val/E_P
mode: min
scheduler: {type: asha, time_attr: epoch, max_t: 150, grace_period: 15, reduction_factor: 3}
resources: {workers: 4, cpus_per_worker: 4.0, gpus_per_worker: 1}
max_concurrent_trials: 2
param_space:
  model.adapter.placement: {grid: [pre_mhsa, post_mhsa, none]}
  model.adapter.depth: {grid: [2, 4, 8]}
