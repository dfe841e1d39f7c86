# TALON with a frozen DINOv3 ViT-S/16 backbone and 8 pre-MHSA adapters (paper tab:spades, ViT-S row).
model:
  backbone:
    name: vits16
    embed_dim: 384
    num_heads: 6
  adapter:
    placement: pre_mhsa
    depth: 8
