# Issue 12 experiment: seed repeat (seed 2) of the CPU ablation's frozen decoder-only row (frozen shipped stand-in).
name: seed_dec2
base: tiny_cpu
dataset: {root: null, format: spades, synthetic: demo}
overrides: {optim.epochs: 12, optim.warmup_epochs: 1, optim.lr: 1.0e-3, train.patience: 12}
metric: val/E_P
mode: min
scheduler: {type: fifo}
resources: {workers: 2, cpus_per_worker: 1.0, gpus_per_worker: 0}
max_concurrent_trials: 1
configs:
  - {model.adapter.placement: none, loss.token.enabled: false, train.seed: 2}
