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
# Loader actors per GPU worker, from a stated calculation (no GPU was lent to measure one): ViT-B/16 at 512 x 512
# costs 0.46 TFLOP per frame forward + backward (torch's FLOP counter on this model); an A100 at 40 % of its
# 312 TFLOP/s bf16 peak takes 125 TFLOP/s, about 270 frames/s; one loader actor delivers about 80 augmented
# 512 x 512 frames/s on one AMD EPYC core (benchmarks/data_pipeline.py --actors 1 2). 270 / 80 -> 4 actors.
train:
  loader_actors: 4
  prefetch_batches: 4
