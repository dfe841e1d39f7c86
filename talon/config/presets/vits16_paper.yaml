# TALON with a frozen DINOv3 ViT-S/16 backbone and 8 pre-MHSA adapters (paper tab:spades, ViT-S row).
model:
  backbone:
    name: vits16
    embed_dim: 384
    num_heads: 6
  adapter:
    placement: pre_mhsa
    depth: 8
# Loader actors per GPU worker, as in vitb16_paper.yaml: ViT-S/16 at 512 x 512 costs 0.24 TFLOP per frame
# forward + backward, about 530 frames/s on an A100 at 40 % of its bf16 peak; 530 / 80 frames/s per actor -> 7.
train:
  loader_actors: 7
  prefetch_batches: 4
