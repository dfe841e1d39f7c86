#!/usr/bin/env bash
# The recipe of the shipped champion, builtin:talon-tiny (issue 42 item 3): the main job's preset (tiny_cpu) on
# the default target, trained on the on-the-fly render source, evaluated on the test split of a dataset generated
# with a seed it never trained on, then written into the package with its card (command, checksums, evaluation).
#   research/talon_tiny.sh WORK [EPOCHS]     # WORK: a work folder (data, runs, MLflow); EPOCHS default 48
# lr 3e-3 on 2 DDP workers x 1 thread: the lever study's best rate, at the layout it was measured on
# (docs/results.md, "The lever study on the new target").
# Rerunning resumes the training run from its last checkpoint and reuses finished steps.
set -euo pipefail
WORK=${1:?usage: research/talon_tiny.sh WORK [EPOCHS]}
EPOCHS=${2:-48}
TRAIN_SEED=0
EVAL_SEED=777
DATA="$WORK/data/tango-240x8-seed$TRAIN_SEED"
HELD_OUT="$WORK/data/tango-120x8-seed$EVAL_SEED"
OUT="$WORK/evaluations/talon-tiny-seed$EVAL_SEED-test"
mkdir -p "$WORK/logs"
[ -f "$DATA/dataset_card.json" ] || talon synth --out "$DATA" --format spades --sequences 240 --frames 8 \
  --width 1280 --height 720 --seed "$TRAIN_SEED" --quiet
[ -f "$HELD_OUT/dataset_card.json" ] || talon synth --out "$HELD_OUT" --format spades --sequences 120 --frames 8 \
  --width 1280 --height 720 --seed "$EVAL_SEED" --quiet
TRAIN=(talon train --config tiny_cpu --data "$DATA" --format spades --workdir "$WORK" --run-name talon-tiny
       optim.epochs="$EPOCHS" optim.lr=3e-3 train.num_workers=2 data.source=render train.patience="$EPOCHS")
"${TRAIN[@]}" | tee "$WORK/logs/train-talon-tiny.log"
BEST=$(sed -n 's/^best checkpoint: //p' "$WORK/logs/train-talon-tiny.log")
EVALUATE=(talon evaluate --model "$BEST" --data "$HELD_OUT" --format spades --split test --workdir "$WORK" --out "$OUT")
[ -f "$OUT/summary.json" ] || "${EVALUATE[@]}"
# The render source draws its sequences with seed `dataset seed + 1 + train.seed` (train.seed 0 here).
python research/ship_model.py talon-tiny "$BEST" "$OUT/summary.json" --data-seeds "$TRAIN_SEED" "$((TRAIN_SEED + 1))" \
  --eval-seed "$EVAL_SEED" \
  --train "${TRAIN[*]}" --evaluate "${EVALUATE[*]}"
