# The paper's main configuration: frozen DINOv3 ViT-B/16, 8 pre-MHSA adapters, 512 x 512 crops, T = 8,
# 4 GPU workers x batch 4. Every other value is the dataclass default (the paper's Implementation Details).
model:
  backbone:
    name: vitb16
    embed_dim: 768
    num_heads: 12
  adapter:
    placement: pre_mhsa
    depth: 8
