"""TALON: token-aligned lightweight adapters for monocular 6-DoF spacecraft pose estimation."""
