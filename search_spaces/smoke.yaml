# Two trials of the tiny CPU preset on the embedded synthetic data: minutes on 2 CPUs (the main job, tests).
name: smoke
base: tiny_cpu
dataset: {root: null, format: spades, synthetic: demo}
overrides: {optim.epochs: 3, optim.warmup_epochs: 1, optim.lr: 1.0e-3}
metric: val/E_P
mode: min
scheduler: {type: asha, time_attr: epoch, max_t: 3, grace_period: 1, reduction_factor: 2}
resources: {workers: 2, cpus_per_worker: 1.0, gpus_per_worker: 0}
max_concurrent_trials: 1
param_space:
  model.adapter.placement: {grid: [pre_mhsa, none]}
