#!/usr/bin/env bash
# Sim-to-real stand-in (issue 37): EPISODES x STEPS episodes of the household objects the default model never saw,
# turned into a robot's recordings (frames + actions.csv) and brought in with `slotctl import`; then SlotTransport
# --init the default scene's BASE_TRANSPORT against the same MINUTES from scratch, and SlotGNN --init BASE_GNN on the
# fine-tuned slots against SlotGNN from scratch on the scratch slots (and, to tell the two inits apart, from scratch
# on the fine-tuned slots). Held out: 10 household episodes of seed 1, collected with ground truth.
#   BASE_TRANSPORT=checkpoints/transport BASE_GNN=checkpoints/gnn bash benchmarks/finetune_quality.sh
# Runs one after another, each with the machine's cores. SAVE=NAME records the figures (benchmarks/record_run.py).
# STAGES=transport stops after the SlotTransport stages (the slots alone, 20 minutes of training in all):
#   STAGES=transport BASE_TRANSPORT=results/transport-quality/transport-s0 bash benchmarks/finetune_quality.sh
set -euo pipefail
OUT=${OUT:-results/finetune}
BASE_TRANSPORT=${BASE_TRANSPORT:-checkpoints/transport}
BASE_GNN=${BASE_GNN:-checkpoints/gnn}
MINUTES=${MINUTES:-10}
EPISODES=${EPISODES:-20}
STEPS=${STEPS:-40}
BIN=${BIN:-.venv/bin}
S="$BIN/slotctl"
mkdir -p "$OUT"
[ -f "$OUT/household.h5" ] || "$S" collect --object-set household --episodes "$EPISODES" --steps "$STEPS" --seed 0 \
  --out "$OUT/household.h5" --workers 2
[ -f "$OUT/test.h5" ] || "$S" collect --object-set household --episodes 10 --steps 20 --seed 1 --out "$OUT/test.h5" \
  --workers 2
if [ ! -f "$OUT/real.h5" ]; then
  rm -rf "$OUT/recordings"
  "$BIN/python" benchmarks/as_recordings.py "$OUT/household.h5" "$OUT/recordings"
  "$S" import "$OUT/recordings" --out "$OUT/real.h5" --json > "$OUT/import.json"
fi
EXTRA=${EXTRA:-}  # more train-transport flags for the fine-tune, e.g. --lr 3e-4
tt() { run=$1; shift; [ -f "$OUT/$run/latest" ] || "$S" train-transport "$OUT/real.h5" --out "$OUT/$run" \
  --time-limit "$MINUTES" "$@" --json > "$OUT/train_$run.json"; }
tg() { run=$1; shift; [ -f "$OUT/$run/latest" ] || "$S" train-gnn "$OUT/real.h5" --out "$OUT/$run" \
  --time-limit "$MINUTES" --eval-every 1000 "$@" --json > "$OUT/train_$run.json"; }
tt transport-init --init "$BASE_TRANSPORT" $EXTRA
tt transport-scratch
for run in init scratch base; do  # base: the default scene's model on the household scenes, not fine-tuned
  ck=$([ $run = base ] && echo "$BASE_TRANSPORT" || echo "$OUT/transport-$run")
  "$S" evaluate "$ck" "$OUT/test.h5" --split all --out "$OUT/eval_transport_$run.png" --json \
    > "$OUT/eval_transport_$run.json"
done
STAGES=${STAGES:-all}
if [ "$STAGES" != transport ]; then
  tg gnn-init --transport "$OUT/transport-init" --init "$BASE_GNN"
  tg gnn-scratch --transport "$OUT/transport-scratch"
  tg gnn-scratch-on-init --transport "$OUT/transport-init"
  "$S" evaluate "$OUT/gnn-init" "$OUT/test.h5" --split all --compare "$OUT/gnn-scratch-on-init" \
    --out "$OUT/rollout_error_init.png" --json > "$OUT/eval_dynamics_init.json"
  "$S" evaluate "$OUT/gnn-scratch" "$OUT/test.h5" --split all --out "$OUT/rollout_error_scratch.png" --json \
    > "$OUT/eval_dynamics_scratch.json"
fi
"$BIN/python" - "$OUT" "$STAGES" <<'PY'
import json, sys
out, stages = sys.argv[1:]
load = lambda name: json.load(open(f"{out}/{name}.json"))
for name in ("eval_transport_base", "eval_transport_init", "eval_transport_scratch"):
    r = load(name)
    print(f"{name}: consistent mIoU {r['miou_consistent']}, mIoU {r['miou']}, MSE {r['mse']}; per entity "
          + ", ".join(f"{e['name']} {e['iou']}" for e in r["entities"]))
for name in () if stages == "transport" else ("eval_dynamics_init", "eval_dynamics_scratch"):
    r = load(name)
    for x in r.get("compare") or [r]:
        print(f"{name} {x['checkpoint']}: 1-step MSE {x['mse_1step']}, mIoU {x['miou_1step']}, "
              f"no change {x['no_change']['mse_1step']}, ceiling {x['ceiling']['mse_1step']}")
PY
if [ -n "${SAVE:-}" ]; then
  "$BIN/python" benchmarks/record_run.py "$OUT" --name "$SAVE" --title "${TITLE:-Fine-tuning on $EPISODES imported episodes, $MINUTES minutes per run}" \
    --what "household stand-in for a real robot: $EPISODES x $STEPS imported episodes, $MINUTES minutes per run, --init $BASE_TRANSPORT / $BASE_GNN against from scratch; held out: 10 household episodes of seed 1" \
    --command "OUT=$OUT STAGES=$STAGES BASE_TRANSPORT=$BASE_TRANSPORT BASE_GNN=$BASE_GNN MINUTES=$MINUTES bash benchmarks/finetune_quality.sh"
fi
