# The CPU ablation's frozen decoder-only and TALON rows on the body-frame stand-in (2 epochs) again with train.seed 1 and 2 (issue 12: do its rows' gains over the shipped stand-in repeat?).
name: body2_seeds
base: tiny_cpu
dataset: {root: null, format: spades, synthetic: demo}
overrides: {optim.epochs: 12, optim.warmup_epochs: 1, optim.lr: 1.0e-3, train.patience: 12, model.backbone.weights: builtin:standin-body2}
metric: val/E_P
mode: min
scheduler: {type: fifo}
resources: {workers: 2, cpus_per_worker: 1.0, gpus_per_worker: 0}
max_concurrent_trials: 1
configs:
  - {model.adapter.placement: none, loss.token.enabled: false, train.seed: 1}
  - {model.adapter.placement: none, loss.token.enabled: false, train.seed: 2}
  - {model.adapter.placement: pre_mhsa, loss.token.enabled: true, train.seed: 1}
  - {model.adapter.placement: pre_mhsa, loss.token.enabled: true, train.seed: 2}
