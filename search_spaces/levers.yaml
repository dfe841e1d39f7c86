# Issue 42's lever study: which change to the CPU TALON row (tiny_cpu: frozen `standin-body2`, 4 pre-MHSA
# adapters with the token loss, 128-px crops, T = 4) buys the most accuracy per CPU-minute on the new target,
# each row changing one setting, all on the on-the-fly render source of the embedded `demo` dataset and trained
# to the end (FIFO). The report's learning_curves.png draws validation E_R against frames seen, one line per row.
# About an hour on 2 AVX2-only cores (fp32): `python ray_jobs/sweep.py --space search_spaces/levers.yaml`.
name: levers
base: tiny_cpu
dataset: {root: null, format: spades, synthetic: demo}
overrides: {optim.epochs: 12, optim.warmup_epochs: 1, optim.lr: 1.0e-3, train.patience: 12, data.source: render}
metric: val/E_P
mode: min
scheduler: {type: fifo}
resources: {workers: 2, cpus_per_worker: 1.0, gpus_per_worker: 0}
max_concurrent_trials: 1
configs:
  - {}
  - {data.image_size: 192}
  - {optim.lr: 3.0e-3}
  - {model.decoder.channels: 64}
  - {model.adapter.bottleneck: 128}
  - {data.clip_len: 2}
  - {model.backbone.trainable: true}
