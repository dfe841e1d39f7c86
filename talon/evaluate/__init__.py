"""Evaluation of a trained model on a dataset split: predictions (`predict`), per-frame table and summary
(`results`), plots (`plots`), the job with its MLflow run (`job`), Ray actors (`distributed`), CLI (`cli`).

This package's own namespace stays light (no torch, no Ray), so `talon --help` does not load them."""

CROP_MODES = ("gt", "full", "tracking")
# offline: windows covering every frame once; online: each frame from the causal window ending at it (the
# stream's answers, `talon.inference.online`); both: the two, and their difference in the summary.
MODES = ("offline", "online", "both")
