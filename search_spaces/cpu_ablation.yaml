# The paper's ablation rows that matter at CPU scale (issue 42 item 4), all on the stand-in backbone that
# `talon pretrain` made (tiny_cpu: frozen `builtin:standin-body2`, 128-px crops, T = 4), on the default target's
# embedded `demo` data rendered on the fly, at the lever study's lr 3e-3 (docs/results.md), over 3 seeds
# (`train.seed`: the initialisation and the rendered clips): the frozen decoder-only row, pre-MHSA with and
# without the token loss, post-MHSA with it, the full fine-tune baseline the paper argues against, and the frozen
# decoder-only row on a RANDOM backbone of the same architecture (what the stand-in must beat). FIFO: every row
# trains to the end, as in the paper. 18 trials, about 1.5 hours on 2 AVX2-only cores (fp32):
# `python ray_jobs/sweep.py --space search_spaces/cpu_ablation.yaml`. (The table in docs/results.md, on the legacy
# target at lr 1e-3 on shards, one seed, is commit 6b32e9a's version of this file.)
name: cpu_ablation
base: tiny_cpu
dataset: {root: null, format: spades, synthetic: demo}
overrides: {optim.epochs: 12, optim.warmup_epochs: 1, optim.lr: 3.0e-3, train.patience: 12, data.source: render}
metric: val/E_P
mode: min
scheduler: {type: fifo}
resources: {workers: 2, cpus_per_worker: 1.0, gpus_per_worker: 0}
max_concurrent_trials: 1
param_space:
  train.seed: {grid: [0, 1, 2]}
configs:
  - {model.adapter.placement: none, loss.token.enabled: false}
  - {model.adapter.placement: pre_mhsa, loss.token.enabled: false}
  - {model.adapter.placement: post_mhsa, loss.token.enabled: true}
  - {model.adapter.placement: pre_mhsa, loss.token.enabled: true}
  - {model.adapter.placement: none, loss.token.enabled: false, model.backbone.trainable: true}
  - {model.adapter.placement: none, loss.token.enabled: false, model.backbone.weights: null}
