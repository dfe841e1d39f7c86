# The eight rows of the paper's ablation table (tab:ablation): ViT-B/16 on SPADES, injection x N_ad x token x crop.
# FIFO so every row trains to the end, as in the paper.
name: paper_ablation
base: vitb16_paper
dataset: {root: /mnt/talon/data/spades, format: spades}
overrides:
  model.backbone.weights: /mnt/talon/weights/dinov3_vitb16_pretrain_lvd1689m.pth
scheduler: {type: fifo}
resources: {workers: 4, cpus_per_worker: 4.0, gpus_per_worker: 1}
max_concurrent_trials: 2
configs:
  - {model.adapter.placement: none, loss.token.enabled: false, data.crop: bbox}
  - {model.adapter.placement: pre_mhsa, model.adapter.depth: 8, loss.token.enabled: false, data.crop: bbox}
  - {model.adapter.placement: pre_mhsa, model.adapter.depth: 8, loss.token.enabled: false, data.crop: full}
  - {model.adapter.placement: pre_mhsa, model.adapter.depth: 8, loss.token.enabled: true, data.crop: full}
  - {model.adapter.placement: pre_mhsa, model.adapter.depth: 2, loss.token.enabled: true, data.crop: bbox}
  - {model.adapter.placement: pre_mhsa, model.adapter.depth: 4, loss.token.enabled: true, data.crop: bbox}
  - {model.adapter.placement: post_mhsa, model.adapter.depth: 8, loss.token.enabled: true, data.crop: bbox}
  - {model.adapter.placement: pre_mhsa, model.adapter.depth: 8, loss.token.enabled: true, data.crop: bbox}
