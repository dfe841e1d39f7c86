# The main job's sweep: TALON (4 pre-MHSA adapters with the token loss) against the frozen decoder-only
# baseline, both on the stand-in backbone (tiny_cpu), on the embedded synthetic data: minutes on 2 CPUs.
name: smoke
base: tiny_cpu
dataset: {root: null, format: spades, synthetic: demo}
# lr 3e-3, clips of T 2 and the render source: the lever study's best rate and, at that rate, its best clip length
# over 3 seeds (docs/results.md, "The lever study on the new target"), on clips rendered on the fly, so that no
# clip is seen twice.
overrides: {optim.epochs: 12, optim.warmup_epochs: 1, optim.lr: 3.0e-3, train.patience: 12, data.source: render,
            data.clip_len: 2}
metric: val/E_P
mode: min
# Rungs after epochs 2, 4 and 8 (0-based), so a clearly worse baseline stops after 3 epochs.
scheduler: {type: asha, time_attr: epoch, max_t: 12, grace_period: 2, reduction_factor: 2}
resources: {workers: 2, cpus_per_worker: 1.0, gpus_per_worker: 0}
max_concurrent_trials: 1
param_space:
  model.adapter.placement: {grid: [pre_mhsa, none]}
