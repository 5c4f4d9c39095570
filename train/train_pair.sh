#!/usr/bin/env bash
# Train the two agents (swing-up, balance) and export the pair as a policy directory.
#   train/train_pair.sh [SEED] [CONFIG_PREFIX] [OUT]
#   train/train_pair.sh 0 train/configs/stable runs/stable_seed0
# writes OUT/swingup/..., OUT/balance/... (curves, logs, checkpoints) and OUT/policy/
# (swingup.npz/.json + balance.npz/.json, loadable with jaxpole.rl.load_policy(OUT/policy)).
set -euo pipefail
SEED=${1:-0}
PREFIX=${2:-train/configs/stable}
OUT=${3:-runs/$(basename "$PREFIX")_seed$SEED}
PY=${PYTHON:-.venv/bin/python}
for TASK in swingup balance; do
  "$PY" -m jaxpole train --config "${PREFIX}_${TASK}.json" --seed "$SEED" \
    --out "$OUT/$TASK"
done
mkdir -p "$OUT/policy"
for TASK in swingup balance; do
  cp "$OUT/$TASK/policy_seed$SEED/$TASK".{npz,json} "$OUT/policy/"
done
"$PY" train/evaluate_policy.py --dir "$OUT/policy" --n 1000 --noise 0.01 0.001 0 \
  --json "$OUT/policy/evaluation.json"
