#!/usr/bin/env bash
# The next release candidate for issue 7: the fine model trained from random weights, with the shipped model's
# recipe (no hold-out, no mirroring, the last EMA), on a 5,100-clip build of seed 1 (the shipped fine model's
# 1,213 clips are its first ids; the build is deterministic per clip id), then Table 1 (paper protocol) and the
# extended protocol, both with and without the break-away, for a paired comparison with the shipped release
# (`compare_runs.py`, here, against the records in experiments/runs). Three device calls on one warm machine,
# each inside the device's 600 s call limit (fifty-second session's measurements, experiments/README.md):
#
#   source experiments/device_prefix.sh && bash experiments/release_5k.sh build   # about 520 s on an H200
#   source experiments/device_prefix.sh && bash experiments/release_5k.sh train   # about 560 s
#   source experiments/device_prefix.sh && bash experiments/release_5k.sh eval    # about 480 s
#
# build: the dataset and the warm-up compile (train_release.sh BUILD_ONLY=1; an H100 builds more slowly, so its
# call may stop short and `train` resumes the build for BUILD_BUDGET_TRAIN seconds). train: refuses to train
# below MIN_KEPT clips (a fresh machine lost the build: run `build` again), then trains and packs the release,
# checkpointing every 5,000 steps so that the same command resumes a killed run. eval: Table 1, then the
# extended seeds, stopping before the call limit (DEADLINE_S after its start).
# What each phase made is copied into OUT (the device tool's $OUT; default ROOT/out). ROOT (/tmp/tr5k) keeps the
# build, the runs and the release between calls while the machine stays warm (it goes back 30 s after a call).
# SMALL=1: every phase at a tiny size on the CPU (32 clips, 40 steps, T10 and T11 with one view).
set -euo pipefail
PHASE=${1:-}
ROOT=${ROOT:-/tmp/tr5k}
OUT=${OUT:-$ROOT/out}
PYTHON=${PYTHON:-python3}
SMALL=${SMALL:-0}
SEEDS=${SEEDS:-0 1}
DEADLINE_S=${DEADLINE_S:-560}
if [ "$SMALL" = "1" ]; then
  CLIPS=${CLIPS:-32}; MIN_KEPT=${MIN_KEPT:-24}; FINE_STEPS=${FINE_STEPS:-40}; TRAIN_BUDGET=${TRAIN_BUDGET:-300}
  BUILD_BUDGET=${BUILD_BUDGET:-600}; BUILD_BUDGET_TRAIN=${BUILD_BUDGET_TRAIN:-600}
  EVAL_TASKS=${EVAL_TASKS:-T10,T11}; PAPER_VIEWS=${PAPER_VIEWS:-0}; EXT_VIEWS=${EXT_VIEWS:-1}
  EXT_INSTANCES=${EXT_INSTANCES:-1}
  export FINE_BATCH=${FINE_BATCH:-8} COARSE_BATCH=${COARSE_BATCH:-4} CHECKPOINT_EVERY=${CHECKPOINT_EVERY:-20}
  export SMALL WORKERS=${WORKERS:-2}
else
  CLIPS=${CLIPS:-5100}; MIN_KEPT=${MIN_KEPT:-5000}; FINE_STEPS=${FINE_STEPS:-26000}; TRAIN_BUDGET=${TRAIN_BUDGET:-420}
  BUILD_BUDGET=${BUILD_BUDGET:-500}; BUILD_BUDGET_TRAIN=${BUILD_BUDGET_TRAIN:-60}
  EVAL_TASKS=${EVAL_TASKS:-all}; PAPER_VIEWS=${PAPER_VIEWS:-0,1,2}; EXT_VIEWS=${EXT_VIEWS:-4}
  EXT_INSTANCES=${EXT_INSTANCES:-2}
fi
mkdir -p "$ROOT" "$OUT"
t_start=$(date +%s)

recipe() {  # the fifty-first and fifty-second sessions' control recipe; only the budgets differ between calls
  CLOSE_TO_STOP=0 INPAINT=cv2 PYTHON=$PYTHON CLIPS=$CLIPS SEED=1 BUILD_GRACE=15 MODELS=fine \
    BASE_RELEASE=assets/checkpoints FINE_STEPS=$FINE_STEPS VAL_FRACTION=0 MIRROR=0 VRB=0 OCTO=0 \
    PYCOLMAP_FRACTION=0 "$@" bash experiments/train_release.sh "$ROOT"
}

copy_back() {  # the small records of ROOT into OUT (logs, reports, configs, tables, plots)
  (cd "$ROOT" && find . -path ./out -prune -o -path ./dataset/shards -prune -o -path ./jax_cache -prune \
     -o -path '*/checkpoints' -prune -o -type f \( -name '*.json' -o -name '*.jsonl' -o -name '*.log' \
     -o -name '*.md' -o -name '*.png' -o -name '*.json.gz' \) -size -8M -print0 |
     tar -czf "$OUT/records_$PHASE.tgz" --null -T -) || true
  nvidia-smi --query-gpu=name,uuid --format=csv,noheader > "$OUT/card.txt" 2>/dev/null || true
  ls -la "$OUT"
}
trap copy_back EXIT

case $PHASE in
  build)
    recipe env BUILD_ONLY=1 BUILD_BUDGET="$BUILD_BUDGET" TRAIN_BUDGET="$TRAIN_BUDGET" ;;
  train)
    recipe env BUILD_BUDGET="$BUILD_BUDGET_TRAIN" TRAIN_BUDGET="$TRAIN_BUDGET" MIN_KEPT="$MIN_KEPT"
    # the candidate's fine weights and its release.json come back whole: shipping them is a copy into
    # assets/checkpoints once Table 1 says so
    cp "$ROOT"/release/release.json "$ROOT"/release/fine-*.safetensors "$OUT"/ ;;
  eval)
    if [ ! -f "$ROOT/release/release.json" ]; then
      echo "release_5k eval: no release in $ROOT/release (run the train phase first, on this machine)" >&2
      exit 3
    fi
    left() { echo $((DEADLINE_S - ($(date +%s) - t_start))); }
    timeout "$(left)" $PYTHON experiments/benchmark.py --policy vidbot --protocol paper --views "$PAPER_VIEWS" \
      --tasks "$EVAL_TASKS" --break-away on,off --checkpoint "$ROOT/release" --out-dir "$ROOT/eval/table1_paper"
    for s in $SEEDS; do
      if [ "$(left)" -lt 60 ]; then echo "release_5k eval: no time left for extended seed $s"; break; fi
      timeout "$(left)" $PYTHON experiments/benchmark.py --policy vidbot --protocol extended \
        --views-per-task "$EXT_VIEWS" --instances "$EXT_INSTANCES" --trajectories 5 --seed "$s" \
        --tasks "$EVAL_TASKS" --break-away on,off --checkpoint "$ROOT/release" --out-dir "$ROOT/eval/extended_seed$s" \
        || echo "release_5k eval: extended seed $s stopped (exit $?)"
    done ;;
  *) echo "usage: bash experiments/release_5k.sh build|train|eval (see its header)" >&2; trap - EXIT; exit 2 ;;
esac
