#!/usr/bin/env bash
# SlotGNN / SlotMLP quality: MINUTES of training each on the slots of a trained SlotTransport, evaluated on held-out
# episodes: 1-step MSE / mIoU beside the no-change and ceiling references, split by whether the push moved an
# object, rollout MSE at 1 / 5 / 10, the slot error per entity; then closed-loop planning trials.
# MODELS="gnn mlp forwgnn kinet" adds Table II's baselines (trained from the frames, no transport) to the same table;
# ForwGNN is left out of planning (it needs each frame's ground truth).
#   TRANSPORT=results/transport-quality/transport-s0 bash benchmarks/dynamics_quality.sh
#   EXTRA="--no-action-frame --frame-weight 1 --image-batch 0 --rollout-steps 1" bash benchmarks/dynamics_quality.sh  # the paper's recipe
# SAVE=NAME also records the figures, with the machine and this command, as results/bench/NAME.json (docs/results.md).
set -euo pipefail
OUT=${OUT:-results/transport-quality}
TRANSPORT=${TRANSPORT:-$OUT/transport-s1}  # seed 0 stayed in the one-slot state here; take the run with the lower final_loss
MINUTES=${MINUTES:-15}
TRIALS=${TRIALS:-20}
EXTRA=${EXTRA:-}  # more train-gnn flags for SlotGNN, e.g. --rounds 2
BIN=${BIN:-.venv/bin}
MODELS=${MODELS:-gnn mlp}
compare=() plans=()
for model in $MODELS; do
  flags=$([ "$model" = gnn ] && echo "$EXTRA" || true)
  case $model in gnn|mlp) src=(--transport "$TRANSPORT") ;; *) src=() ;; esac
  "$BIN/slotctl" train-gnn "$OUT/train.h5" "${src[@]}" --out "$OUT/$model" --model "$model" \
    --time-limit "$MINUTES" --eval-every 1000 $flags --json > "$OUT/train_$model.json"
  [ "$model" = gnn ] && continue
  compare+=(--compare "$OUT/$model")
  [ "$model" = forwgnn ] || plans+=(--compare "$OUT/$model")
done
"$BIN/slotctl" evaluate "$OUT/gnn" "$OUT/test.h5" --split all "${compare[@]}" --out "$OUT/rollout_error.png" \
  --json > "$OUT/eval_dynamics.json"
"$BIN/slotctl" plan "$OUT/gnn" --sim --trials "$TRIALS" "${plans[@]}" --out "$OUT/plan" --json > "$OUT/plan.json"
cat "$OUT/eval_dynamics.json"
if [ -n "${SAVE:-}" ]; then
  "$BIN/python" benchmarks/record_run.py "$OUT" --name "$SAVE" --title "${TITLE:-Dynamics quality: $MODELS, $MINUTES minutes each}" \
    --what "$MODELS, $MINUTES minutes each (gnn and mlp on $TRANSPORT); held out: 10 episodes of seed 1; $TRIALS planning trials" \
    --command "OUT=$OUT TRANSPORT=$TRANSPORT MINUTES=$MINUTES TRIALS=$TRIALS MODELS='$MODELS' EXTRA='$EXTRA' bash benchmarks/dynamics_quality.sh"
fi
