# Token-alignment prior width sigma and softmax temperature tau around the paper's 0.35 / 0.1.
name: sigma_tau
base: vitb16_paper
dataset: {root: /mnt/talon/data/spades, format: spades}
overrides:
  model.backbone.weights: /mnt/talon/weights/dinov3_vitb16_pretrain_lvd1689m.pth
scheduler: {type: asha, time_attr: epoch, max_t: 150, grace_period: 15, reduction_factor: 3}
resources: {workers: 4, cpus_per_worker: 4.0, gpus_per_worker: 1}
max_concurrent_trials: 2
param_space:
  loss.token.sigma: {grid: [0.25, 0.35, 0.5]}
  loss.token.tau: {grid: [0.05, 0.1, 0.2]}
