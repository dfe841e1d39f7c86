# Issue 42's lever study, second part: the learning rate, the first part's (`levers.yaml`) best lever, pushed
# further, and the best rate there (3e-3) with its second-best lever, the 64-channel decoder; everything else as
# there (12 epochs of the CPU TALON row on the render source, FIFO).
# About 20 minutes on 2 AVX2-only cores: `python ray_jobs/sweep.py --space search_spaces/levers_lr.yaml`.
name: levers_lr
base: tiny_cpu
dataset: {root: null, format: spades, synthetic: demo}
overrides: {optim.epochs: 12, optim.warmup_epochs: 1, optim.lr: 1.0e-3, train.patience: 12, data.source: render}
metric: val/E_P
mode: min
scheduler: {type: fifo}
resources: {workers: 2, cpus_per_worker: 1.0, gpus_per_worker: 0}
max_concurrent_trials: 1
configs:
  - {optim.lr: 6.0e-3}
  - {optim.lr: 1.0e-2}
  - {optim.lr: 3.0e-3, model.decoder.channels: 64}
