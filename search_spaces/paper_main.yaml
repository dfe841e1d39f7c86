# The paper's main runs (tab:spades): ViT-S/16 and ViT-B/16 with 8 pre-MHSA adapters, 4 workers x 1 GPU per
# trial, batch 4 per GPU, 512 x 512 crops, T = 8, 150 epochs with early stopping (patience 15).
name: paper_main
base: vitb16_paper
dataset: {root: /mnt/talon/data/spades, format: spades}
overrides: {train.batch_size: 4, data.image_size: 512, data.clip_len: 8}
scheduler: {type: fifo}
resources: {workers: 4, cpus_per_worker: 8.0, gpus_per_worker: 1}
max_concurrent_trials: 1
configs:
  - model.backbone.name: vits16
    model.backbone.embed_dim: 384
    model.backbone.num_heads: 6
    model.backbone.weights: /mnt/talon/weights/dinov3_vits16_pretrain_lvd1689m.pth
  - model.backbone.name: vitb16
    model.backbone.embed_dim: 768
    model.backbone.num_heads: 12
    model.backbone.weights: /mnt/talon/weights/dinov3_vitb16_pretrain_lvd1689m.pth
