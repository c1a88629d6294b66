#!/usr/bin/env bash
# Builds the demonstration dataset and trains the three models of the shipped checkpoint on one GPU, then packs
# the release (float16 safetensors). The exact run behind assets/checkpoints is in experiments/README.md.
#
#   CLIPS=5000 WORKERS=16 bash experiments/train_release.sh results/train_release
#
# Environment knobs (defaults = the release run):
#   CLIPS (5000) FRAMES (24) WORKERS (all cores) SEED (0)   dataset: clips of the 13 families, frames per clip
#   BUILD_BUDGET (250 s)   the build stops cleanly at this wall time; training uses the shards committed by then
#   BUILD_GRACE (45 s)   a build still running this long after its budget is killed (its committed shards stay)
#   GOAL_STEPS CONTACT_STEPS FINE_STEPS (2500 2500 6000), COARSE_BATCH (32), FINE_BATCH (64), TRAIN_BUDGET (150 s
#   per model, a safety net: a run stopped by it says so in its log and summary)
#   GOAL_HW CONTACT_HW (empty: the dataset's 256x448)   train that predictor on images resized to HxW
#   WARM_COMPILE (1)   while the build runs, compile each training step once (on the first committed shard) into
#       the persistent compilation cache, so that the real runs start stepping at once (a GPU compile of the
#       goal predictor took 128 s otherwise); the warm-up runs go to $OUT_ROOT/warm/ and read only the first
#       committed shards that fill the largest batch ($OUT_ROOT/warm/data, links), not a finished build's every clip;
#       it is skipped where an earlier call finished it ($OUT_ROOT/warm/done.json, e.g. a BUILD_ONLY=1 call)
#   BUILD_ONLY (0)   1: stop after the build and the warm-up compile (both resumable), e.g. a first call under a
#       device's time limit; the same command without it then resumes the build and trains
#   MIN_KEPT (0)   refuse to train (exit 3) unless the build has kept at least this many clips, e.g. MIN_KEPT=5000
#       for issue 7's dataset size: a second call on a fresh machine would otherwise resume a lost build for
#       BUILD_BUDGET seconds and train on the few clips that made
#   CHECKPOINT_EVERY (5000)   steps between training checkpoints: a run killed from outside (a device's time limit)
#       keeps its last one, and the same command resumes from it
#   VRB (1) VRB_STEPS (2000)   also train the VRB baseline's direction network (issue 8) -> $OUT_ROOT/vrb/release
#   OCTO (1) OCTO_STEPS (2000)   also train the Octo baseline, both action heads -> $OUT_ROOT/octo{,_diffusion}/release
#   INIT_FROM (empty)   a release folder (e.g. assets/checkpoints) whose goal/contact/fine parameters start the three
#       runs (fine-tuning on this build's clips; use another SEED for new clips); WARMUP then re-warms the rate
#   PYCOLMAP_FRACTION (0.05)   share of clips through real pycolmap (0: none, where the wheel is not installed)
#   LABEL_TRAJECTORY (hand)   the labels' trajectory: hand (the hand centre's path, the original) | part (the held
#       part point's path under the part's tracked motion; experiments/README.md)
#   MODELS (goal contact fine)   the models trained here; the others are taken from BASE_RELEASE (default
#       INIT_FROM) when the release is packed (e.g. MODELS="goal fine" INIT_FROM=assets/checkpoints to fine-tune
#       on new labels the two models that depend on the trajectory labels)
#   INPAINT (cv2)   the hand-less observation frame: cv2 (cv2.inpaint) | clean (the hand-less render; README)
#   CLOSE_TO_STOP (0)   1: closing demonstrations push the part shut against its stop (build-dataset --close-to-stop)
#   MIN_HAND_FRACTION (0.5)   the quality filter's least share of frames with the hand found (1: every frame)
#   X0_SKIP (1)   train the fine model with the preconditioned output (vidbot train fine --x0-skip; the release's)
#   FINE_CUBE (empty: 0.65, the original's)   the fine model's trajectory cube half side in metres (vidbot train fine
#       --cube-half-side; paths longer than it along their goal direction are clipped)
#   FINE_GOAL_FRAME (empty: camera)   the fine model's goal condition frame, camera | cube (--goal-frame)
#   VAL_FRACTION (0.05) VAL_EVERY (500)   hold out every 20th clip and score goal/contact/fine on them every 500
#       steps; the release packs each run's best-scoring parameters (params_best/; 0: no hold-out, the last EMA).
#       The sixth session's fine model, trained without it, had 0.9 cm x0 error on its own clips, 6.9 cm on new ones
#   MIRROR (0.5)   share of the training samples mirrored left-right (vidbot train --mirror; goal/contact/fine)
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
BUILD_GRACE=${BUILD_GRACE:-45}
GOAL_STEPS=${GOAL_STEPS:-2500}
CONTACT_STEPS=${CONTACT_STEPS:-2500}
FINE_STEPS=${FINE_STEPS:-6000}
COARSE_BATCH=${COARSE_BATCH:-32}
FINE_BATCH=${FINE_BATCH:-64}
WARMUP=${WARMUP:-200}
TRAIN_BUDGET=${TRAIN_BUDGET:-150}
GOAL_HW=${GOAL_HW:-}
CONTACT_HW=${CONTACT_HW:-}
WARM_COMPILE=${WARM_COMPILE:-1}
VRB=${VRB:-1}
VRB_STEPS=${VRB_STEPS:-2000}
OCTO=${OCTO:-1}
OCTO_STEPS=${OCTO_STEPS:-2000}
DATA=${DATA:-$OUT_ROOT/dataset}
MODELS=${MODELS:-goal contact fine}
BASE_RELEASE=${BASE_RELEASE:-${INIT_FROM:-}}
X0_SKIP=${X0_SKIP:-1}
FINE_CUBE=${FINE_CUBE:-}
FINE_GOAL_FRAME=${FINE_GOAL_FRAME:-}
VAL_FRACTION=${VAL_FRACTION:-0.05}
VAL_EVERY=${VAL_EVERY:-500}
MIRROR=${MIRROR:-0.5}
for m in $MODELS; do case $m in goal|contact|fine) ;; *) echo "MODELS: unknown model $m (goal contact fine)"; exit 2 ;; esac; done
case " $MODELS " in *" goal "*" contact "*" fine "*) ;; *)
  if [ -z "$BASE_RELEASE" ]; then echo "MODELS=\"$MODELS\" needs BASE_RELEASE (or INIT_FROM) for the others"; exit 2; fi ;;
esac
SMALL_FLAG=""
CHECKPOINT_EVERY=${CHECKPOINT_EVERY:-5000}
BUILD_ONLY=${BUILD_ONLY:-0}
MIN_KEPT=${MIN_KEPT:-0}
CLOSE_FLAG=""
case ${CLOSE_TO_STOP:-0} in 0) ;; 1) CLOSE_FLAG="--close-to-stop" ;; *) echo "CLOSE_TO_STOP: 0 or 1"; exit 2 ;; esac
if [ "${SMALL:-0}" = "1" ]; then SMALL_FLAG="--small"; fi
PYTHON=${PYTHON:-python}
VIDBOT="$PYTHON -m vidbot_jax.cli"
mkdir -p "$OUT_ROOT"
export MUJOCO_GL=${MUJOCO_GL:-egl} PYTHONUNBUFFERED=1

export XLA_PYTHON_CLIENT_PREALLOCATE=false
export JAX_COMPILATION_CACHE_DIR=${JAX_COMPILATION_CACHE_DIR:-$OUT_ROOT/jax_cache}
export JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS=1
hw_flag() { if [ -n "$1" ]; then echo "--resize-hw $1"; fi; }
init_flag() { case $1 in goal|contact|fine) if [ -n "${INIT_FROM:-}" ]; then echo "--init-from $INIT_FROM"; fi ;; esac; }
fine_flags() {  # the fine model's own options
  if [ "$1" != "fine" ]; then return; fi
  if [ "$X0_SKIP" = "1" ]; then echo "--x0-skip"; fi
  if [ -n "$FINE_CUBE" ]; then echo "--cube-half-side $FINE_CUBE"; fi
  if [ -n "$FINE_GOAL_FRAME" ]; then echo "--goal-frame $FINE_GOAL_FRAME"; fi
}
val_flags() { case $1 in goal|contact|fine) echo "--val-fraction $VAL_FRACTION --val-every $VAL_EVERY --mirror $MIRROR" ;; esac; }
wants() { case " $MODELS " in *" $1 "*) return 0 ;; *) return 1 ;; esac; }
train() {  # model steps batch memory-fraction out-dir budget hw
  XLA_PYTHON_CLIENT_MEM_FRACTION=$4 $VIDBOT train "$1" --out-dir "$5" --data "$DATA" --steps "$2" \
    --batch-size "$3" --seed "$SEED" --warmup-steps "$WARMUP" --log-every 50 --checkpoint-every "$CHECKPOINT_EVERY" \
    --time-budget-s "$6" $(val_flags "$1") $(hw_flag "$7") $(init_flag "$1") $(fine_flags "$1") $SMALL_FLAG
}
train_all() {  # out-root budget: the three trainings concurrently on the one GPU
  local main=() extra=()
  if wants goal; then
    train goal "$GOAL_STEPS" "$COARSE_BATCH" 0.38 "$1/goal" "$2" "$GOAL_HW" > "$1/goal.log" 2>&1 & main+=($!)
  fi
  if wants contact; then
    train contact "$CONTACT_STEPS" "$COARSE_BATCH" 0.28 "$1/contact" "$2" "$CONTACT_HW" > "$1/contact.log" 2>&1 &
    main+=($!)
  fi
  if wants fine; then
    train fine "$FINE_STEPS" "$FINE_BATCH" 0.22 "$1/fine" "$2" "" > "$1/fine.log" 2>&1 & main+=($!)
  fi
  if [ "$VRB" = "1" ]; then
    train vrb "$VRB_STEPS" "$COARSE_BATCH" 0.04 "$1/vrb" "$2" "" > "$1/vrb.log" 2>&1 & extra+=($!)
  fi
  if [ "$OCTO" = "1" ]; then  # the baselines' failures do not fail the release
    train octo "$OCTO_STEPS" "$COARSE_BATCH" 0.03 "$1/octo" "$2" "" > "$1/octo.log" 2>&1 & extra+=($!)
    train octo-diffusion "$OCTO_STEPS" "$COARSE_BATCH" 0.03 "$1/octo_diffusion" "$2" "" \
      > "$1/octo_diffusion.log" 2>&1 & extra+=($!)
  fi
  local rc=0
  for p in "${extra[@]}"; do wait "$p" || echo "a baseline's training failed (see its log)"; done
  for p in "${main[@]}"; do wait "$p" || rc=1; done
  return $rc
}

t0=$(date +%s)
$VIDBOT build-dataset --out-dir "$DATA" --num-clips "$CLIPS" --workers "$WORKERS" --seed "$SEED" --source demos \
  --frames "$FRAMES" --height 256 --width 448 --colmap-first-octave 0 --colmap-features 1024 --pycolmap-fraction "${PYCOLMAP_FRACTION:-0.05}" \
  --label-trajectory "${LABEL_TRAJECTORY:-hand}" --inpaint "${INPAINT:-cv2}" --min-hand-fraction "${MIN_HAND_FRACTION:-0.5}" \
  $CLOSE_FLAG \
  --time-budget-s "$BUILD_BUDGET" > "$OUT_ROOT/build.log" 2>&1 & pb=$!
# The build stops itself at its budget; a build that has not exited BUILD_GRACE s later (one H100 run hung after
# its pool was torn down, with its shards committed) is killed, and training goes on with the committed shards.
build_deadline=$((t0 + BUILD_BUDGET + BUILD_GRACE))
WARM_NOW=$WARM_COMPILE
if [ "$WARM_NOW" = "1" ] && [ -f "$OUT_ROOT/warm/done.json" ]; then
  # a BUILD_ONLY=1 call compiled the steps already: the cache has them (same knobs), and redoing it costs a
  # device call 20-40 s of process start and cache reads
  echo "the warm-up compile was done by an earlier call ($OUT_ROOT/warm/done.json): not repeated"
  WARM_NOW=0
fi
if [ "$WARM_NOW" = "1" ]; then
  # The compiled step depends on the shapes and configs only (not on the data), so a few shards are enough: as
  # many samples as the largest batch needs after the hold-out (one 32-sample shard failed the fine model's
  # 64-sample batch, and its real run then spent 145 s of its budget compiling).
  max_batch=$(( COARSE_BATCH > FINE_BATCH ? COARSE_BATCH : FINE_BATCH ))
  enough_samples() {
    $PYTHON -c "import math, sys; from vidbot_jax.data.format import completed_shards
n = sum(m['num_samples'] for m in completed_shards(sys.argv[1]).values())
sys.exit(0 if n - math.ceil(n * float(sys.argv[3])) >= int(sys.argv[2]) + 1 else 1)" "$DATA" "$max_batch" "$VAL_FRACTION" \
      2> /dev/null
  }
  # stop waiting at the build's deadline too: the kill below must not wait on a build that commits too little
  until enough_samples || ! kill -0 $pb 2> /dev/null || [ "$(date +%s)" -ge $build_deadline ]; do
    sleep 3
  done
  # A finished build (a resumed one) has every clip committed: the warm-up reads the first shards only, through
  # links (5,084 clips loaded twice cost 2 min of an H200 call whose fine run then missed its checkpoint).
  mkdir -p "$OUT_ROOT/warm"
  $PYTHON - "$DATA" "$OUT_ROOT/warm/data" "$max_batch" "$VAL_FRACTION" << 'PY'
import math, os, shutil, sys
from vidbot_jax.data.format import completed_shards, shard_paths
src, dst, batch, val = sys.argv[1], sys.argv[2], int(sys.argv[3]), float(sys.argv[4])
shutil.rmtree(dst, ignore_errors=True)
os.makedirs(os.path.join(dst, "shards"))
shutil.copy(os.path.join(src, "dataset.json"), dst)
n = 0
for index, meta in sorted(completed_shards(src).items()):
    if n - math.ceil(n * val) >= batch + 1:
        break
    n += meta["num_samples"]
    for p in shard_paths(src, index):
        os.symlink(os.path.abspath(p), os.path.join(dst, "shards", os.path.basename(p)))
PY
  (DATA="$OUT_ROOT/warm/data"; train_all "$OUT_ROOT/warm" 0 && echo "{\"warm_compile_s\": $(($(date +%s) - t0))}" > "$OUT_ROOT/warm/done.json") &
  pw=$!
fi
build_killed=0
while kill -0 $pb 2> /dev/null; do
  if [ "$(date +%s)" -ge "$build_deadline" ]; then
    echo "the build is still running ${BUILD_GRACE} s past its ${BUILD_BUDGET} s budget: killing it" \
      "(training uses the shards committed so far)"
    pkill -KILL -P $pb 2> /dev/null || true
    kill -KILL $pb 2> /dev/null || true
    build_killed=1
    break
  fi
  sleep 2
done
build_rc=0
wait $pb || build_rc=$?
grep -v "^I20\|^W20" "$OUT_ROOT/build.log" | tail -25 || true
if [ "$build_killed" = "1" ]; then
  $PYTHON -c "import sys; from vidbot_jax.data.build import write_report_for; print(write_report_for(sys.argv[1]))" \
    "$DATA" > "$OUT_ROOT/build_report_after_kill.log" 2>&1 || true
elif [ "$build_rc" -ne 0 ]; then
  echo "the dataset build failed (exit $build_rc; see $OUT_ROOT/build.log)"
  exit 1
fi
if ! ls "$DATA"/shards/*.npz > /dev/null 2>&1; then echo "the build committed no shard"; exit 1; fi
t1=$(date +%s)
echo "{\"build_wall_s\": $((t1 - t0))}" > "$OUT_ROOT/build_time.json"
if [ "$WARM_NOW" = "1" ]; then wait $pw || echo "warm-up compile failed (the real runs compile themselves)"; fi
t1b=$(date +%s)
if [ "$BUILD_ONLY" = "1" ]; then
  echo "{\"build_wall_s\": $((t1 - t0)), \"warm_wait_s\": $((t1b - t1))}" > "$OUT_ROOT/build_time.json"
  echo "BUILD_ONLY=1: the dataset and the warm-up compile are done; the same command without it resumes and trains"
  exit 0
fi
if [ "$MIN_KEPT" -gt 0 ]; then
  kept=$($PYTHON -c "import sys; from vidbot_jax.data.format import completed_shards
print(sum(m['num_samples'] for m in completed_shards(sys.argv[1]).values()))" "$DATA")
  if [ "$kept" -lt "$MIN_KEPT" ]; then
    echo "MIN_KEPT=$MIN_KEPT: the build in $DATA has kept $kept clips; not training (build more, e.g. BUILD_ONLY=1)"
    exit 3
  fi
  echo "the build has kept $kept clips (MIN_KEPT=$MIN_KEPT)"
fi
status=0
train_all "$OUT_ROOT" "$TRAIN_BUDGET" || status=1
t2=$(date +%s)
echo "{\"build_wall_s\": $((t1 - t0)), \"warm_wait_s\": $((t1b - t1)), \"train_wall_s\": $((t2 - t1b))}" \
  > "$OUT_ROOT/build_time.json"
for m in $MODELS; do tail -c 1500 "$OUT_ROOT/$m.log"; done
if [ $status -ne 0 ]; then echo "a training run failed"; exit 1; fi
release_args=()
for m in $MODELS; do release_args+=("--$m" "$OUT_ROOT/$m"); done
if [ -n "$BASE_RELEASE" ]; then release_args+=(--base-release "$BASE_RELEASE"); fi
$PYTHON experiments/make_release.py "${release_args[@]}" --out "$OUT_ROOT/release" --dataset "$DATA" \
  --note "experiments/train_release.sh CLIPS=$CLIPS FRAMES=$FRAMES SEED=$SEED INIT_FROM=${INIT_FROM:-} MODELS=$MODELS FINE_CUBE=${FINE_CUBE:-} FINE_GOAL_FRAME=${FINE_GOAL_FRAME:-} LABEL_TRAJECTORY=${LABEL_TRAJECTORY:-hand} MIN_HAND_FRACTION=${MIN_HAND_FRACTION:-0.5}"
