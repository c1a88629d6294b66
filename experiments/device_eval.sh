#!/usr/bin/env bash
# Everything the release is judged by, in one GPU call: Table 1 (paper and extended protocols), Table 2, and the
# speed benchmarks of issues 4-6. Each step has its own time limit so that one slow step cannot starve the rest.
#
#   OUT=/some/dir bash experiments/device_eval.sh
#
# Each step writes OUT/<step>/<timestamp>/{config.json, metrics.json, table.md, success.png}. Where only files
# at most two folders below a results folder come back (the device tool's $OUT, 8 files), run it with another
# OUT and copy the files wanted up, e.g. `OUT=/tmp/eval bash experiments/device_eval.sh; cp
# /tmp/eval/table2_paper/*/metrics.json "$OUT"/`: a metrics.json left deeper is lost.
# Knobs: STEPS (the steps to run, in order; default all), CHECKPOINT (release folder; default the shipped one),
# PAPER_VIEWS (0,1,2), DEADLINE (epoch s), EXT_VIEWS (20) EXT_INSTANCES (5) EXT_TRAJ (5), ABL_VIEWS (10)
# ABL_INSTANCES (2), LIMIT_* (seconds), BASELINES (the baseline policies of step table1_baselines; each run with
# both protocols, the extended one at BASE_VIEWS (5) BASE_INSTANCES (2) BASE_TRAJ (5)), RL_SEEDS (0,1,2,3,4)
# RL_EPISODES (12) for step robot_learning (§4.5; resumable: re-running continues its state.npz); RL_ARGS: more
# flags for experiments/robot_learning.py (e.g. "--buffer-guidance trajectory").
set -uo pipefail
OUT=${OUT:-results/device_eval}
PYTHON=${PYTHON:-python}
EXT_VIEWS=${EXT_VIEWS:-20}
EXT_INSTANCES=${EXT_INSTANCES:-5}
EXT_TRAJ=${EXT_TRAJ:-5}
ABL_VIEWS=${ABL_VIEWS:-10}
ABL_INSTANCES=${ABL_INSTANCES:-2}
BASELINES=${BASELINES:-vrb gapartnet octo octo-diffusion gflow where2act}
mkdir -p "$OUT"
export MUJOCO_GL=${MUJOCO_GL:-egl} PYTHONUNBUFFERED=1
DEADLINE=${DEADLINE:-0}  # optional: epoch seconds by which every step must have ended (later steps are skipped)
step() {  # name limit command...
  local name=$1 limit=$2
  shift 2
  local t0
  t0=$(date +%s)
  if [ "$DEADLINE" -gt 0 ]; then
    local left=$((DEADLINE - t0))
    if [ "$left" -lt 30 ]; then echo "{\"step\": \"$name\", \"skipped\": \"deadline\"}" | tee -a "$OUT/steps.jsonl"; return; fi
    if [ "$left" -lt "$limit" ]; then limit=$left; fi
  fi
  timeout "$limit" "$@" > "$OUT/$name.log" 2>&1
  echo "{\"step\": \"$name\", \"rc\": $?, \"wall_s\": $(($(date +%s) - t0))}" | tee -a "$OUT/steps.jsonl"
}
export JAX_COMPILATION_CACHE_DIR=${JAX_COMPILATION_CACHE_DIR:-/tmp/jax_cache}  # shared by the steps below
export JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS=1
STEPS=${STEPS:-table1_paper table2_paper table1_extended table2_extended bench_sampling bench_extraction}
CKPT_FLAG=""
if [ -n "${CHECKPOINT:-}" ]; then CKPT_FLAG="--checkpoint $CHECKPOINT"; fi
for s in $STEPS; do
  case $s in
    table1_paper) step table1_paper "${LIMIT_TABLE1:-300}" $PYTHON experiments/benchmark.py --policy vidbot \
      --protocol paper --views "${PAPER_VIEWS:-0,1,2}" --out-dir "$OUT/table1_paper" $CKPT_FLAG ;;
    table2_paper) step table2_paper "${LIMIT_TABLE2:-330}" $PYTHON experiments/ablation.py --protocol paper \
      --out-dir "$OUT/table2_paper" $CKPT_FLAG ;;
    table1_extended) step table1_extended "${LIMIT_TABLE1_EXT:-150}" $PYTHON experiments/benchmark.py \
      --policy vidbot --protocol extended --views-per-task "$EXT_VIEWS" --instances "$EXT_INSTANCES" \
      --trajectories "$EXT_TRAJ" --out-dir "$OUT/table1_ext" $CKPT_FLAG ;;
    table2_extended) step table2_extended "${LIMIT_TABLE2_EXT:-130}" $PYTHON experiments/ablation.py \
      --protocol extended --views-per-task "$ABL_VIEWS" --instances "$ABL_INSTANCES" --trajectories "$EXT_TRAJ" \
      --out-dir "$OUT/table2_ext" $CKPT_FLAG ;;
    table1_baselines) for p in $BASELINES; do
        step "baseline_$p" "${LIMIT_BASELINE:-120}" $PYTHON experiments/benchmark.py --policy "$p" --protocol both \
          --views-per-task "${BASE_VIEWS:-5}" --instances "${BASE_INSTANCES:-2}" --trajectories "${BASE_TRAJ:-5}" \
          --out-dir "$OUT/baselines" $CKPT_FLAG
      done ;;
    robot_learning) step robot_learning "${LIMIT_RL:-300}" $PYTHON experiments/robot_learning.py \
      --seeds "${RL_SEEDS:-0,1,2,3,4}" --episodes "${RL_EPISODES:-12}" --backend mjx --out-dir "$OUT/robot_learning" \
      ${RL_ARGS:-} ;;
    bench_sampling) step bench_sampling "${LIMIT_SAMPLING:-60}" $PYTHON experiments/bench_sampling.py --repeats 3 \
      --dtype bfloat16 --collision field ;;
    bench_extraction) step bench_extraction "${LIMIT_EXTRACTION:-50}" $PYTHON experiments/bench_extraction.py \
      --repeats 5 ;;
    *) echo "unknown step $s" >&2; exit 2 ;;
  esac
done
