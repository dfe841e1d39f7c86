# Adapter depth L in {2, 4, 8}, pre-MHSA, ViT-B/16 on SPADES (the paper's depth ablation).
name: depth
base: vitb16_paper
dataset: {root: /mnt/talon/data/spades, format: spades}
overrides:
  model.backbone.weights: /mnt/talon/weights/dinov3_vitb16_pretrain_lvd1689m.pth
scheduler: {type: asha, time_attr: epoch, max_t: 150, grace_period: 15, reduction_factor: 3}
resources: {workers: 4, cpus_per_worker: 4.0, gpus_per_worker: 1}
max_concurrent_trials: 3
param_space:
  model.adapter.depth: {grid: [2, 4, 8]}
