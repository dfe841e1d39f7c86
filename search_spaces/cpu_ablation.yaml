# The paper's ablation rows that matter at CPU scale, all on the stand-in backbone that `talon pretrain` made
# (tiny_cpu: frozen `builtin:standin-body2`, 128-px crops, T = 4), on the embedded synthetic data (`demo` size),
# plus the full fine-tune baseline the paper argues against, and the frozen decoder-only row on a RANDOM backbone of
# the same architecture (what the stand-in must beat). FIFO: every row trains to the end, as in the paper.
# About 30 minutes on 2 cores with AVX-512 BF16 (bf16), 58 on 2 AVX2-only cores (fp32):
# `python ray_jobs/sweep.py --space search_spaces/cpu_ablation.yaml`.
name: cpu_ablation
base: tiny_cpu
dataset: {root: null, format: spades, synthetic: demo}
overrides: {optim.epochs: 12, optim.warmup_epochs: 1, optim.lr: 1.0e-3, train.patience: 12}
metric: val/E_P
mode: min
scheduler: {type: fifo}
resources: {workers: 2, cpus_per_worker: 1.0, gpus_per_worker: 0}
max_concurrent_trials: 1
configs:
  - {model.adapter.placement: none, loss.token.enabled: false}
  - {model.adapter.placement: pre_mhsa, loss.token.enabled: false}
  - {model.adapter.placement: post_mhsa, loss.token.enabled: true}
  - {model.adapter.placement: pre_mhsa, loss.token.enabled: true}
  - {model.adapter.placement: none, loss.token.enabled: false, model.backbone.trainable: true}
  - {model.adapter.placement: none, loss.token.enabled: false, model.backbone.weights: null}
