# Issue 42's lever study, fifth part: clip length T 2 over seeds 0-2 in fp32, like the CPU ablation's T 4 rows.
# `levers_3e3.yaml` and `levers_clip.yaml` ran T 2 in bf16 on an AVX-512 BF16
# CPU, where oneDNN's bf16 weight gradient of the adapters' temporal convolution was wrong for clips shorter
# than its kernel (`talon/model/temporal.py`), so their T 2 rows trained those weights on a wrong gradient.
# T 4 was not affected: its seeds are the CPU ablation's TALON row, in fp32. About 20 minutes on 2 cores:
# `python ray_jobs/sweep.py --space search_spaces/levers_clip_fp32.yaml`.
name: levers_clip_fp32
base: tiny_cpu
dataset: {root: null, format: spades, synthetic: demo}
overrides: {optim.epochs: 12, optim.warmup_epochs: 1, optim.lr: 3.0e-3, train.patience: 12, data.source: render,
            data.clip_len: 2, optim.precision: fp32}
metric: val/E_P
mode: min
scheduler: {type: fifo}
resources: {workers: 2, cpus_per_worker: 1.0, gpus_per_worker: 0}
max_concurrent_trials: 1
param_space:
  train.seed: {grid: [0, 1, 2]}
