#!/usr/bin/env bash
# Builds the demonstration dataset and trains the three models of the shipped checkpoint on one GPU, then packs
# the release (float16 safetensors). The exact run behind assets/checkpoints is in experiments/README.md.
#
#   CLIPS=5000 WORKERS=16 bash experiments/train_release.sh results/train_release
#
# Environment knobs (defaults = the release run):
#   CLIPS (5000) FRAMES (24) WORKERS (all cores) SEED (0)   dataset: clips of the 13 families, frames per clip
#   BUILD_BUDGET (250 s)   the build stops cleanly at this wall time; training uses the shards committed by then
#   GOAL_STEPS CONTACT_STEPS FINE_STEPS (2500 2500 6000), COARSE_BATCH (32), FINE_BATCH (64), TRAIN_BUDGET (150 s
#   per model, a safety net: a run stopped by it says so in its log and summary)
#   SMALL=1   tiny models (a CPU dry run of the whole script)
# The three trainings run concurrently on the one GPU (each takes a share of its memory: the goal predictor at
# 256x448 needs about 0.65 GB of activations per sample, so its batch is 32).
set -euo pipefail
OUT_ROOT=${1:-results/train_release}
CLIPS=${CLIPS:-5000}
FRAMES=${FRAMES:-24}
WORKERS=${WORKERS:-0}
SEED=${SEED:-0}
BUILD_BUDGET=${BUILD_BUDGET:-250}
GOAL_STEPS=${GOAL_STEPS:-2500}
CONTACT_STEPS=${CONTACT_STEPS:-2500}
FINE_STEPS=${FINE_STEPS:-6000}
COARSE_BATCH=${COARSE_BATCH:-32}
FINE_BATCH=${FINE_BATCH:-64}
WARMUP=${WARMUP:-200}
TRAIN_BUDGET=${TRAIN_BUDGET:-150}
DATA=${DATA:-$OUT_ROOT/dataset}
SMALL_FLAG=""
if [ "${SMALL:-0}" = "1" ]; then SMALL_FLAG="--small"; fi
PYTHON=${PYTHON:-python}
VIDBOT="$PYTHON -m vidbot_jax.cli"
mkdir -p "$OUT_ROOT"
export MUJOCO_GL=${MUJOCO_GL:-egl} PYTHONUNBUFFERED=1

t0=$(date +%s)
$VIDBOT build-dataset --out-dir "$DATA" --num-clips "$CLIPS" --workers "$WORKERS" --seed "$SEED" --source demos \
  --frames "$FRAMES" --height 256 --width 448 --colmap-first-octave 0 --colmap-features 1024 \
  --time-budget-s "$BUILD_BUDGET" 2>&1 | grep -v "^I20\|^W20" | tail -25
t1=$(date +%s)
echo "{\"build_wall_s\": $((t1 - t0))}" > "$OUT_ROOT/build_time.json"

export XLA_PYTHON_CLIENT_PREALLOCATE=false
train() {  # model steps batch memory-fraction
  XLA_PYTHON_CLIENT_MEM_FRACTION=$4 $VIDBOT train "$1" --out-dir "$OUT_ROOT/$1" --data "$DATA" --steps "$2" \
    --batch-size "$3" --seed "$SEED" --warmup-steps "$WARMUP" --log-every 50 --checkpoint-every 100000 \
    --time-budget-s "$TRAIN_BUDGET" $SMALL_FLAG > "$OUT_ROOT/$1.log" 2>&1
}
train goal "$GOAL_STEPS" "$COARSE_BATCH" 0.42 & p1=$!
train contact "$CONTACT_STEPS" "$COARSE_BATCH" 0.30 & p2=$!
train fine "$FINE_STEPS" "$FINE_BATCH" 0.22 & p3=$!
status=0
wait $p1 || status=1
wait $p2 || status=1
wait $p3 || status=1
t2=$(date +%s)
echo "{\"build_wall_s\": $((t1 - t0)), \"train_wall_s\": $((t2 - t1))}" > "$OUT_ROOT/build_time.json"
for m in goal contact fine; do tail -c 1500 "$OUT_ROOT/$m.log"; done
if [ $status -ne 0 ]; then echo "a training run failed"; exit 1; fi
$PYTHON experiments/make_release.py --goal "$OUT_ROOT/goal" --contact "$OUT_ROOT/contact" --fine "$OUT_ROOT/fine" \
  --out "$OUT_ROOT/release" --dataset "$DATA" --note "experiments/train_release.sh CLIPS=$CLIPS FRAMES=$FRAMES"
