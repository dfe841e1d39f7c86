# The paper-fidelity switches (README "Paper-fidelity switches", defaults in talon/config/schema.py), each flipped
# alone against TALON as the CPU ablation trains it (cpu_ablation.yaml's pre-MHSA row with the token loss, on
# the stand-in, the embedded demo data, the same recipe), so each row differs from the first in one setting.
# FIFO: every row trains to the end. Its table in docs/results.md (32 minutes on 2 AVX-512-BF16 cores) is commit
# aae6a68's version, at lr 1e-3 on shards: `python ray_jobs/sweep.py --space search_spaces/fidelity.yaml`.
name: fidelity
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
  - {loss.smooth_on: prediction}
  - {model.decoder.gamma_init: -6.9068}
  - {optim.lr_step: epoch}
  - {optim.decay: all}
  - {loss.token.detach_prototype: true}
  - {loss.token.source: mean}
