#!/usr/bin/env bash
# SlotTransport quality target (issue 3): train on 100 episodes x 20 pushes (seed 0) for MINUTES each, with and
# without the transport, and the original Slot Attention (--recipe locatello2020, the paper's Table I baseline), for
# each training seed in SEEDS (whether the slots leave the one-slot state in time varies from seed to seed, so one
# seed says little), then evaluate all on 10 held-out episodes of another seed. MODELS picks among the three.
#   bash benchmarks/transport_quality.sh                      # default scene, 30 minutes per run, seeds 0 and 1
#   CAMERA=top OBJECTS=5 OUT=results/top5 bash benchmarks/transport_quality.sh   # top camera, 5 primitives
#   CAMERA=top OBJECTS=5 OBJECT_SET=household SEEDS=0 OUT=results/table1 bash benchmarks/transport_quality.sh  # Table I
#   WARMUP=0 SEEDS=0 bash benchmarks/transport_quality.sh    # SlotTransport with the transport from step 0
#   PRECISION=fp32 SEEDS=0 bash benchmarks/transport_quality.sh   # as a CPU without fast bf16 runs it
#   EXTRA=--key-position OUT=results/key-position SEEDS=1 bash benchmarks/transport_quality.sh  # keys see position
#   CAMERA=top OBJECTS=5 EXTRA="--slots 9 --compile" SEEDS=0 OUT=results/top5-k9 bash benchmarks/transport_quality.sh
#   MINUTES=60 SEEDS=1 EXTRA=--compile OUT=results/60min bash benchmarks/transport_quality.sh  # twice the budget
#   CAMERA=top OBJECTS=5 COLLECT=--retract SEEDS=1 EXTRA=--compile OUT=results/top5-retract bash benchmarks/transport_quality.sh
#   CAMERA=top OBJECTS=5 OBJECT_SET=household COLLECT="--size 96" MODELS=transport SEEDS=0 OUT=results/table1-96 bash benchmarks/transport_quality.sh  # a larger image
#   CURVE=3000 MINUTES=120 MODELS="transport slot-attention" SEEDS=0 CAMERA=top OBJECTS=5 OBJECT_SET=household \
#     OUT=results/curve SAVE=table1-curve-avx2 bash benchmarks/transport_quality.sh   # a held-out learning curve
#   MODELS="transport cue" SEEDS=0 CAMERA=top OBJECTS=5 OBJECT_SET=household OUT=results/cue bash benchmarks/transport_quality.sh  # --robot-cue gate
#   MODELS="cue-target slot-attention-target" EXTRA="--warmup 0.005" SEEDS=0 CAMERA=top OBJECTS=5 OBJECT_SET=household \
#     OUT=results/cue bash benchmarks/transport_quality.sh   # --robot-cue target, with and without the transport
#   COLLECT=--depth EXTRA=--depth-target MODELS=cue-target ... bash benchmarks/transport_quality.sh  # depth as a target
# CURVE=N runs the held-out checks every N steps on test.h5 (--eval-data), each entity's IoU with the time: the
# record then holds the curve and results/bench/NAME.png its plot.
# SAVE=NAME also records the figures, with the machine and this command, as results/bench/NAME.json (docs/results.md).
set -euo pipefail
OUT=${OUT:-results/transport-quality}
MINUTES=${MINUTES:-30}
CAMERA=${CAMERA:-angled}
OBJECTS=${OBJECTS:-3}
WARMUP=${WARMUP:-0.2}  # --transport-warmup: a fraction of the run
PRECISION=${PRECISION:-auto}
SEEDS=${SEEDS:-0 1}
EXTRA=${EXTRA:-}  # more train-transport flags for both models, e.g. --key-position
CURVE=${CURVE:-}  # held-out checks on test.h5 every CURVE steps (a learning curve); empty: on the valid split every 1000
COLLECT=${COLLECT:-}  # more collect flags, e.g. --retract (the arm out of view in every frame)
OBJECT_SET=${OBJECT_SET:-primitives}
MODELS=${MODELS:-transport slot-attention locatello}
BIN=${BIN:-.venv/bin}
scene=(--camera "$CAMERA" --objects "$OBJECTS" --object-set "$OBJECT_SET" --steps 20 --workers 2 --resume $COLLECT)
"$BIN/slotctl" collect --out "$OUT/train.h5" --episodes 100 --seed 0 "${scene[@]}"
"$BIN/slotctl" collect --out "$OUT/test.h5" --episodes 10 --seed 1 "${scene[@]}"
for seed in $SEEDS; do
  for model in $MODELS; do
    case $model in
      transport) flags=(--transport-warmup "$WARMUP") ;;
      cue) flags=(--transport-warmup "$WARMUP" --robot-cue gate) ;;  # slot 0 may take only the robot's silhouette
      cue-target) flags=(--transport-warmup "$WARMUP" --robot-cue target) ;;  # slot 0's mask learns the silhouette
      slot-attention-target) flags=(--no-transport --robot-cue target) ;;
      slot-attention) flags=(--no-transport) ;;
      locatello) flags=(--recipe locatello2020) ;;
      *) echo "unknown model $model (transport, cue, cue-target, slot-attention, slot-attention-target, locatello)" >&2; exit 2 ;;
    esac
    run=$model-s$seed
    "$BIN/slotctl" train-transport "$OUT/train.h5" --out "$OUT/$run" --seed "$seed" --time-limit "$MINUTES" \
      "${flags[@]}" --precision "$PRECISION" $([ -n "$CURVE" ] && echo "--eval-every $CURVE --eval-data $OUT/test.h5" \
      || echo "--eval-every 1000") $([ "$model" = locatello ] || echo "$EXTRA") --json \
      > "$OUT/train_$run.json"
    "$BIN/slotctl" evaluate "$OUT/$run" "$OUT/test.h5" --split all --precision "$PRECISION" --out "$OUT/eval_$run.png" \
      --json > "$OUT/eval_$run.json"
  done
done
cat "$OUT"/eval_*.json
if [ -n "${SAVE:-}" ]; then
  "$BIN/python" benchmarks/record_run.py "$OUT" --name "$SAVE" --title "${TITLE:-Slot quality: $MODELS, $MINUTES minutes each, camera $CAMERA, $OBJECTS $OBJECT_SET objects}" \
    --what "$MODELS, $MINUTES minutes each, camera $CAMERA, $OBJECTS $OBJECT_SET objects, seeds $SEEDS; held out: 10 episodes of seed 1" \
    --command "CURVE='$CURVE' OUT=$OUT MINUTES=$MINUTES CAMERA=$CAMERA OBJECTS=$OBJECTS OBJECT_SET=$OBJECT_SET WARMUP=$WARMUP PRECISION=$PRECISION SEEDS='$SEEDS' MODELS='$MODELS' EXTRA='$EXTRA' COLLECT='$COLLECT' bash benchmarks/transport_quality.sh"
fi
