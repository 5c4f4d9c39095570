#!/usr/bin/env bash
# Train the shipped recipe's two agents (swing-up, balance; jaxpole.rl.pair_configs)
# for one seed, export the pair to OUT/policy/ and score it on 1000 Table-3 plants
# (no noise, lab sensing, paper noise) into OUT/policy/evaluation.json.
#   train/train_pair.sh [SEED] [OUT] [BUDGET]
#   train/train_pair.sh 0 runs/pair_seed0 full
# The recipe is defined once, jaxpole.rl.pair.RECIPE (`jaxpole train --recipe TASK`
# starts from it); the paper's configuration (Table 2) is `jaxpole train --preset
# paper`.
set -euo pipefail
SEED=${1:-0}
OUT=${2:-runs/pair_seed$SEED}
BUDGET=${3:-full}
PY=${PYTHON:-.venv/bin/python}
"$PY" -m jaxpole.rl.pair "$SEED" "$OUT" --budget "$BUDGET"
