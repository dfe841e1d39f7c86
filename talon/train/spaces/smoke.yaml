# The main job's sweep: TALON (4 pre-MHSA adapters with the token loss) against the frozen decoder-only
# baseline, both on the stand-in backbone (tiny_cpu), on the embedded synthetic data: minutes on 2 CPUs.
name: smoke
base: tiny_cpu
dataset: {root: null, format: spades, synthetic: demo}
overrides: {optim.epochs: 12, optim.warmup_epochs: 1, optim.lr: 1.0e-3, train.patience: 12}
metric: val/E_P
mode: min
scheduler: {type: asha, time_attr: epoch, max_t: 12, grace_period: 4, reduction_factor: 2}
resources: {workers: 2, cpus_per_worker: 1.0, gpus_per_worker: 0}
max_concurrent_trials: 1
param_space:
  model.adapter.placement: {grid: [pre_mhsa, none]}
