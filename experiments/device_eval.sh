#!/usr/bin/env bash
# Everything the release is judged by, in one GPU call: Table 1 (paper and extended protocols), Table 2, and the
# speed benchmarks of issues 4-6. Each step has its own time limit so that one slow step cannot starve the rest.
#
#   OUT=/some/dir bash experiments/device_eval.sh
#
# Knobs: EXT_VIEWS (20) EXT_INSTANCES (5) EXT_TRAJ (5), ABL_VIEWS / ABL_INSTANCES (as EXT_*), LIMIT_* (seconds).
set -uo pipefail
OUT=${OUT:-results/device_eval}
PYTHON=${PYTHON:-python}
EXT_VIEWS=${EXT_VIEWS:-20}
EXT_INSTANCES=${EXT_INSTANCES:-5}
EXT_TRAJ=${EXT_TRAJ:-5}
ABL_VIEWS=${ABL_VIEWS:-$EXT_VIEWS}
ABL_INSTANCES=${ABL_INSTANCES:-$EXT_INSTANCES}
mkdir -p "$OUT"
export MUJOCO_GL=${MUJOCO_GL:-egl} PYTHONUNBUFFERED=1
step() {  # name limit command...
  local name=$1 limit=$2
  shift 2
  local t0
  t0=$(date +%s)
  timeout "$limit" "$@" > "$OUT/$name.log" 2>&1
  echo "{\"step\": \"$name\", \"rc\": $?, \"wall_s\": $(($(date +%s) - t0))}" | tee -a "$OUT/steps.jsonl"
}
step table1 "${LIMIT_TABLE1:-200}" $PYTHON experiments/benchmark.py --policy vidbot --protocol both \
  --views-per-task "$EXT_VIEWS" --instances "$EXT_INSTANCES" --trajectories "$EXT_TRAJ" --out-dir "$OUT/benchmark"
step table2 "${LIMIT_TABLE2:-240}" $PYTHON experiments/ablation.py --protocol both \
  --views-per-task "$ABL_VIEWS" --instances "$ABL_INSTANCES" --trajectories "$EXT_TRAJ" --out-dir "$OUT/ablation"
step bench_sampling "${LIMIT_SAMPLING:-60}" $PYTHON experiments/bench_sampling.py --repeats 3 --dtype bfloat16 \
  --collision field
step bench_extraction "${LIMIT_EXTRACTION:-60}" $PYTHON experiments/bench_extraction.py --repeats 5
step bench_coarse "${LIMIT_COARSE:-60}" $PYTHON experiments/bench_coarse.py --batch 32 --repeats 20
