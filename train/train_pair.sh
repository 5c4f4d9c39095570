#!/usr/bin/env bash
# Train a recipe's two agents (swing-up, balance; jaxpole.rl.recipes) for one seed,
# export the pair to OUT/policy/ and score it on 1000 Table-3 plants (no noise, lab
# sensing, paper noise) into OUT/policy/evaluation.json.
#   train/train_pair.sh [SEED] [OUT] [RECIPE]
#   train/train_pair.sh 0 runs/pair_seed0            # the default recipe (shipped)
#   train/train_pair.sh 0 runs/paper_seed0 paper     # Table 2 as written
# RECIPE defaults to jaxpole.rl.recipes.DEFAULT (python -m jaxpole.rl.pair_cli's).
set -euo pipefail
SEED=${1:-0}
OUT=${2:-runs/pair_seed$SEED}
PY=${PYTHON:-.venv/bin/python}
if [ $# -ge 3 ]; then
  exec "$PY" -m jaxpole.rl.pair_cli "$SEED" "$OUT" --recipe "$3"
fi
exec "$PY" -m jaxpole.rl.pair_cli "$SEED" "$OUT"
