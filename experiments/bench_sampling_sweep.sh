#!/usr/bin/env bash
# Issue 6: the guided-sampling benchmark under the settings that can move its latency and throughput, one JSON
# line per configuration into $OUT/sweep.jsonl (the full JSON of each run beside it).
#
#   OUT=/some/dir bash experiments/bench_sampling_sweep.sh
#
# Knobs: PYTHON, REPEATS (3), LIMIT (per configuration, s; 160), CONFIGS (names below, in order). The benchmark's
# default chunk is 65 observations (195 = 3 x 65); chunk15 / chunk39 are the smaller ones measured before.
set -uo pipefail
OUT=${OUT:-results/bench_sampling_sweep}
PYTHON=${PYTHON:-python}
REPEATS=${REPEATS:-3}
LIMIT=${LIMIT:-160}  # one configuration took 90-130 s on an H100 (two compilations, three passes)
mkdir -p "$OUT"
# All listed command types, WHILE and CONDITIONAL included: the K-step loop then runs as one CUDA graph.
GRAPH_FLAGS="--xla_gpu_enable_command_buffer=FUSION,CUBLAS,CUBLASLT,CUSTOM_CALL,CUDNN,CONDITIONAL,WHILE"
CONFIGS=${CONFIGS:-base graphs unroll4 graphs_unroll4 chunk39 chunk15}
for c in $CONFIGS; do
  flags="" extra=()
  case $c in
    base) ;;
    unroll2) extra=(--unroll 2) ;;
    unroll4) extra=(--unroll 4) ;;
    chunk15) extra=(--chunk 15) ;;
    chunk39) extra=(--chunk 39) ;;
    chunk65) extra=(--chunk 65) ;;
    graphs) flags=$GRAPH_FLAGS ;;
    graphs_unroll4) flags=$GRAPH_FLAGS extra=(--unroll 4) ;;
    graphs_chunk39) flags=$GRAPH_FLAGS extra=(--chunk 39) ;;
    *) echo "unknown configuration $c" >&2; exit 2 ;;
  esac
  t0=$(date +%s)
  xla="${XLA_FLAGS:-}${flags:+ $flags}"  # XLA refuses an XLA_FLAGS of blanks (it reads it as a file name)
  env ${xla:+XLA_FLAGS="$xla"} timeout "$LIMIT" $PYTHON experiments/bench_sampling.py --repeats "$REPEATS" \
    --dtype bfloat16 --collision field "${extra[@]}" > "$OUT/$c.json" 2> "$OUT/$c.err"
  rc=$?
  $PYTHON - "$c" "$rc" "$(($(date +%s) - t0))" "$OUT/$c.json" >> "$OUT/sweep.jsonl" <<'PY'
import json, sys
name, rc, wall, path = sys.argv[1], int(sys.argv[2]), int(sys.argv[3]), sys.argv[4]
row = {"config": name, "rc": rc, "wall_s": wall}
try:
    r = json.load(open(path))
    row.update(device=r["device"], single_ms=r["single"]["median_ms"], single_first_s=r["single"]["first_call_s"],
               chunk=r["chunk"]["observations"], chunk_ms=r["chunk"]["median_ms"],
               throughput_s=r["throughput"]["wall_s"], throughput_obs=r["throughput"]["observations"],
               ms_per_obs=r["throughput"]["ms_per_observation"],
               recompiled=r["single"]["recompiled_on_new_inputs"] or r["chunk"]["recompiled_on_new_inputs"])
except Exception as e:  # noqa: BLE001 - a failed configuration is recorded, not fatal
    row["error"] = repr(e)[:200]
print(json.dumps(row))
PY
  tail -1 "$OUT/sweep.jsonl"
done
