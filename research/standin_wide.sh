#!/usr/bin/env bash
# A 384-wide, 6-block stand-in (issue 42 item 1): the width at which issue 40's step benchmark runs the step at
# about half the GEMM peak (docs/results.md, "Other shapes"), from random init, on the on-the-fly stream of
# random crafts, with their box corners (up to the box's symmetries) and object coordinates. About 15 minutes an
# epoch on 2 AVX2 cores, 24 epochs; rerunning resumes from the last epoch's checkpoint. Then, given a labelled
# dataset of the default target, the frozen-token probe of the result beside random init and standin-body2.
#   research/standin_wide.sh WORK [PROBE_DATA]
set -euo pipefail
WORK=${1:?usage: research/standin_wide.sh WORK [PROBE_DATA]}
WIDE=(model.backbone.embed_dim=384 model.backbone.num_heads=6)
talon pretrain --workdir "$WORK" --out "$WORK/standin-w384.pth" --run-name standin-w384 \
  --sequences 1200 --frames 4 --image 384 --data-seed 3000 "${WIDE[@]}" model.backbone.weights=null \
  model.dense_head=true loss.dense_frame=body loss.dense_kind=coords \
  optim.epochs=24 optim.warmup_epochs=1 optim.lr=1e-3 optim.precision=fp32
if [ -n "${2:-}" ]; then
  python research/feature_probe.py --data "$2" --workdir "$WORK/probe" "${WIDE[@]}" --weights random \
    "$WORK/standin-w384.pth" | tee "$WORK/probe-w384.txt"
  python research/feature_probe.py --data "$2" --workdir "$WORK/probe" --weights random builtin:standin-body2 \
    | tee "$WORK/probe-w128.txt"
fi
