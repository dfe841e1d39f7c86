#!/usr/bin/env bash
# builtin:talon-tiny's zero-shot figures on a foreign render (issue 42 item 3): the test split of the held-out
# seed of research/talon_tiny.sh (144 frames), then the same poses under other lights (the generator's sun,
# Earth and exposure), through another camera chain (research/foreign_render.py: lens, blur, JPEG), and both.
#   research/foreign_render.sh WORK
# Rerunning reuses every dataset and evaluation already written.
set -euo pipefail
WORK=${1:?usage: research/foreign_render.sh WORK}
SEED=777
HELD_OUT="$WORK/data/tango-120x8-seed$SEED"
LIGHTS="$WORK/data/tango-120x8-seed$SEED-sun90-135"
SYNTH=(talon synth --format spades --sequences 120 --frames 8 --width 1280 --height 720 --seed "$SEED" --quiet)
[ -f "$HELD_OUT/dataset_card.json" ] || "${SYNTH[@]}" --out "$HELD_OUT"
[ -f "$LIGHTS/dataset_card.json" ] || "${SYNTH[@]}" --out "$LIGHTS" --sun-phase-deg 90 135 --earth-rate 0.8 \
  --exposure-jitter 0.6
[ -d "$WORK/data/chain-seed$SEED" ] || python research/foreign_render.py "$HELD_OUT" "$WORK/data/chain-seed$SEED"
[ -d "$WORK/data/foreign-seed$SEED" ] || python research/foreign_render.py "$LIGHTS" "$WORK/data/foreign-seed$SEED"
for pair in "original:$HELD_OUT" "lights:$LIGHTS" "chain:$WORK/data/chain-seed$SEED" \
            "foreign:$WORK/data/foreign-seed$SEED"; do
  name=${pair%%:*}; data=${pair#*:}
  [ -f "$WORK/evaluations/$name/summary.json" ] || talon evaluate --model builtin:talon-tiny --data "$data" \
    --format spades --split test --crop gt --workdir "$WORK" --out "$WORK/evaluations/$name"
done
