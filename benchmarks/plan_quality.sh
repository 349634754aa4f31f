#!/usr/bin/env bash
# Planning quality (issue 52): closed-loop `plan --sim` trials of a SlotGNN (and every --compare model, random
# pushes, with ORACLE=1 the simulator as the model) on each setting in SETTINGS, TRIALS trials each from --seed
# SEED; every rate comes with its 95 % Wilson interval in OUT/plan_SETTING.json.
#   GNN=results/transport-quality/gnn MLP=results/transport-quality/mlp bash benchmarks/plan_quality.sh
#   SETTINGS="2push disturb2" TRIALS=100 GNN=... bash benchmarks/plan_quality.sh   # some settings only
# Settings: 2push (2-push goals, 10 pushes), 4push (4-push goals, 20), all (every object moved, 20), disturb2
# (2-push goals, 2 disturbances, 20 pushes).
# SAVE=NAME also records the figures, with the machine and this command, as results/bench/NAME.json (docs/results.md).
set -euo pipefail
OUT=${OUT:-results/plan-quality}
GNN=${GNN:?GNN=the SlotGNN run directory}
MLP=${MLP:-}
TRIALS=${TRIALS:-100}
SEED=${SEED:-1000}
SETTINGS=${SETTINGS:-2push 4push all disturb2}
ORACLE=${ORACLE:-}
EXTRA=${EXTRA:-}  # more plan flags, e.g. --optimizer mppi
BIN=${BIN:-.venv/bin}
mkdir -p "$OUT"
for setting in $SETTINGS; do
  case $setting in
    2push) flags=(--goal-pushes 2 --max-steps 10) ;;
    4push) flags=(--goal-pushes 4 --max-steps 20) ;;
    all) flags=(--goal-pushes all --max-steps 20) ;;
    disturb2) flags=(--goal-pushes 2 --disturb 2 --max-steps 20) ;;
    *) echo "unknown setting $setting (2push, 4push, all, disturb2)" >&2; exit 2 ;;
  esac
  "$BIN/slotctl" plan "$GNN" --sim --trials "$TRIALS" --seed "$SEED" "${flags[@]}" \
    $([ -n "$MLP" ] && echo "--compare $MLP") $([ -n "$ORACLE" ] && echo --oracle) $EXTRA \
    --out "$OUT/strips_$setting" --json > "$OUT/plan_$setting.json.part"
  mv "$OUT/plan_$setting.json.part" "$OUT/plan_$setting.json"  # a run that fails keeps the last one's figures
done
if [ -n "${SAVE:-}" ]; then
  "$BIN/python" benchmarks/record_run.py "$OUT" --name "$SAVE" --title "${TITLE:-Planning: $SETTINGS, $TRIALS trials each}" \
    --what "$SETTINGS; $TRIALS trials each from seed $SEED; SlotGNN $GNN${MLP:+, SlotMLP $MLP}${ORACLE:+, the oracle}" \
    --command "OUT=$OUT GNN=$GNN MLP='$MLP' TRIALS=$TRIALS SEED=$SEED SETTINGS='$SETTINGS' ORACLE='$ORACLE' EXTRA='$EXTRA' bash benchmarks/plan_quality.sh"
fi
