#!/usr/bin/env bash
# Issue 41's study: the main job's preset (tiny_cpu: frozen standin-body2, 4 pre-MHSA adapters, token loss) on
# the default target, trained on the on-the-fly source against the shards over the same number of steps (one
# worker each), then each run's best checkpoint evaluated on the fixed test split, with the near-symmetry
# read-out of `talon evaluate`.
#   research/render_study.sh WORK [EPOCHS]      # WORK: a work folder (data, runs, MLflow); EPOCHS default 12
# Prints each run's per-epoch validation lines and each evaluation's summary.md; MLflow holds the curves.
set -euo pipefail
WORK=${1:?usage: research/render_study.sh WORK [EPOCHS]}
EPOCHS=${2:-12}
DATA="$WORK/data/tango-240x8"
mkdir -p "$WORK/logs"
[ -f "$DATA/dataset_card.json" ] || talon synth --out "$DATA" --format spades --sequences 240 --frames 8 \
  --width 1280 --height 720 --seed 0 --quiet
for SRC in shards render; do
  LOG="$WORK/logs/train-$SRC.log"
  talon train --config tiny_cpu --data "$DATA" --format spades --workdir "$WORK" --run-name "study-$SRC" \
    optim.epochs="$EPOCHS" optim.lr=1e-3 data.source="$SRC" > "$LOG" 2>&1
  grep -A $((EPOCHS + 3)) "^run study-$SRC" "$LOG"
  BEST=$(sed -n 's/^best checkpoint: //p' "$LOG")
  OUT="$WORK/evaluations/study-$SRC-test"
  [ -f "$OUT/summary.json" ] || talon evaluate --model "$BEST" --data "$DATA" --format spades --split test \
    --workdir "$WORK" --out "$OUT" > "$WORK/logs/evaluate-$SRC.log" 2>&1
  cat "$OUT/summary.md"
done
