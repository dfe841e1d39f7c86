# Issue 42's lever study, third part: the levers of the first part (`levers.yaml`) that changed the speed or the
# shape of the data, tried again at its best learning rate, 3e-3 (the demo's TALON trial, the first row), each
# row changing one setting; everything else as there (12 epochs of the CPU TALON row on the render source, FIFO).
# About 35 minutes on 2 cores: `python ray_jobs/sweep.py --space search_spaces/levers_3e3.yaml`.
name: levers_3e3
base: tiny_cpu
dataset: {root: null, format: spades, synthetic: demo}
overrides: {optim.epochs: 12, optim.warmup_epochs: 1, optim.lr: 3.0e-3, train.patience: 12, data.source: render}
metric: val/E_P
mode: min
scheduler: {type: fifo}
resources: {workers: 2, cpus_per_worker: 1.0, gpus_per_worker: 0}
max_concurrent_trials: 1
configs:
  - {}
  - {data.clip_len: 2}
  - {model.backbone.trainable: true}
  - {data.image_size: 192}
