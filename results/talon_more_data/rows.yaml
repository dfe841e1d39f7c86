# Issue 12 experiment: the main job's TALON row (tiny_cpu: frozen shipped stand-in, 4 pre-MHSA adapters, token
# loss) on 5x the target data, 6 epochs. The data: `talon synth --out data-1200x8 --format spades --sequences 1200
# --frames 8 --seed 21 --split-fractions 0.85 0.1 0.05` (1,020 training sequences, 8,160 frames), then
# `python ray_jobs/sweep.py --space rows.yaml --workdir W` from the folder that holds data-1200x8.
name: big_rows
base: tiny_cpu
dataset: {root: data-1200x8, format: spades}
overrides: {optim.epochs: 6, optim.warmup_epochs: 1, optim.lr: 1.0e-3, train.patience: 12}
metric: val/E_P
mode: min
scheduler: {type: fifo}
resources: {workers: 2, cpus_per_worker: 1.0, gpus_per_worker: 0}
max_concurrent_trials: 1
configs:
  - {model.adapter.placement: pre_mhsa, loss.token.enabled: true}
