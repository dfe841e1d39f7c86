# Issue 42's lever study, fourth part: clip length T 2, the best row of `levers_3e3.yaml` (seed 0), over two more
# seeds, to tell its gain from the seeds' spread. T 4's seeds are the CPU ablation's TALON row
# (`cpu_ablation.yaml`, the same settings). About 13 minutes on 2 cores:
# `python ray_jobs/sweep.py --space search_spaces/levers_clip.yaml`.
name: levers_clip
base: tiny_cpu
dataset: {root: null, format: spades, synthetic: demo}
overrides: {optim.epochs: 12, optim.warmup_epochs: 1, optim.lr: 3.0e-3, train.patience: 12, data.source: render,
            data.clip_len: 2}
metric: val/E_P
mode: min
scheduler: {type: fifo}
resources: {workers: 2, cpus_per_worker: 1.0, gpus_per_worker: 0}
max_concurrent_trials: 1
param_space:
  train.seed: {grid: [1, 2]}
