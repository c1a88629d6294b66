#!/usr/bin/env bash
# Here, after `release_5k.sh eval`: the rule declared before the run (experiments/README.md, fifty-third session),
# applied by experiments/ship_rule.py to the records that call brought back, against the shipped release's runs
# of the same trials. The candidate ships unless it is significantly below the shipped release (exact McNemar,
# two-sided p < 0.05, more trials lost than won) on Table 1 or on the extended seeds pooled, both with the
# protocol's break-away. The same test held for good is written beside it for the record; it does not decide.
#
#   bash experiments/decide_5k.sh FILES_AT [TRAIN_FILES_AT]
#
# FILES_AT: the folder holding records_eval.tgz (the eval call's files_at). TRAIN_FILES_AT (optional): the train
# call's files_at; given it and a SHIP verdict, the candidate's release.json and fine-*.safetensors replace the
# shipped ones in assets/checkpoints (the goal and contact files stay: the candidate's release names them), and
# the release is loaded once to check it. Run `bash experiments/device_trip.sh restore` first.
#
# SHIPPED_T1 / SHIPPED_EXT default to the records of the release this script judged against in the fifty-fifth
# session (the 1,213-clip fine model). Its SHIP made the 5,084-clip model the shipped one; to judge a later
# candidate against that, set SHIPPED_T1=experiments/runs/table1_paper_h200_2026-12-25_s55_5k_jaw_tips and
# SHIPPED_EXT=experiments/runs/extended_gpu_det_2026-12-25_s55_5k (as the fifty-seventh session did). Its SHIP
# made J_normal at half weight the shipped setting; against the release shipped now, set
# SHIPPED_T1=experiments/runs/table1_paper_h100_2026-12-25_s57_normal_half_jaw_tips and
# SHIPPED_EXT=experiments/runs/extended_gpu_det_2026-12-25_s57_normal_half.
#
# Writes OUTD (results/decide_5k): the unpacked records, verdict_breakaway.json, verdict_nobreak.json and
# compare_runs.py's paired tables and plots. Exit 0: ship; 1: do not ship; 2: records missing or of other trials.
set -euo pipefail
FILES=${1:?usage: bash experiments/decide_5k.sh FILES_AT [TRAIN_FILES_AT] (see its header)}
TRAIN_FILES=${2:-}
PYTHON=${PYTHON:-python3}
SEEDS=${SEEDS:-0 1}
SHIPPED_T1=${SHIPPED_T1:-experiments/runs/table1_paper_h200_2026-12-24_s46_det_jaw_tips}
SHIPPED_EXT=${SHIPPED_EXT:-experiments/runs/extended_gpu_det_2026-12-24_s46}
OUTD=${OUTD:-results/decide_5k}
if [ ! -f "$FILES/records_eval.tgz" ]; then
  echo "decide_5k: no records_eval.tgz in $FILES (the eval call's files)" >&2; exit 2
fi
mkdir -p "$OUTD"
tar -xzf "$FILES/records_eval.tgz" -C "$OUTD"
run_of() {  # the newest run folder of one protocol run and executor setting ("" or _nobreak)
  ls -d "$OUTD"/eval/"$1"/attach_jaw_tips"$2"/*/ 2>/dev/null | sort | tail -1
}
decision=2
for nb in "" _nobreak; do
  t1=$(run_of table1_paper "$nb")
  if [ -z "$t1" ]; then echo "decide_5k: no Table 1 run${nb:+ ($nb)} in the records" >&2; exit 2; fi
  args=(--pair table1 paper "$SHIPPED_T1$nb" "$t1")
  $PYTHON experiments/compare_runs.py --labels shipped,5k "$SHIPPED_T1$nb" "$t1" \
    --out-dir "$OUTD/compare_table1${nb:-_breakaway}" > /dev/null
  for s in $SEEDS; do
    d=$(run_of "extended_seed$s" "$nb")
    if [ -z "$d" ]; then echo "decide_5k: no extended seed $s run${nb:+ ($nb)}: judged without it" >&2; continue; fi
    args+=(--pair extended extended "$SHIPPED_EXT/seed$s/jaw_tips$nb" "$d")
    $PYTHON experiments/compare_runs.py --protocol extended --labels shipped,5k "$SHIPPED_EXT/seed$s/jaw_tips$nb" \
      "$d" --out-dir "$OUTD/compare_extended_seed$s${nb:-_breakaway}" > /dev/null
  done
  set +e
  $PYTHON experiments/ship_rule.py --out "$OUTD/verdict${nb:-_breakaway}.json" "${args[@]}" > /dev/null
  r=$?
  set -e
  if [ "$r" = 2 ]; then exit 2; fi
  if [ -z "$nb" ]; then decision=$r; fi
  $PYTHON - "$OUTD/verdict${nb:-_breakaway}.json" "$([ -z "$nb" ] && echo "break-away on" || echo "held for good")" <<'EOF'
import json, sys
v = json.load(open(sys.argv[1]))
for name, g in v["groups"].items():
    print(f"{sys.argv[2]:>14} {name:>8}: shipped {g['shipped_pct']:.1f} %, candidate {g['candidate_pct']:.1f} % "
          f"({g['trials']} trials, lost {g['lost']} / won {g['won']}, p = {g['p_two_sided']:.4f})")
EOF
done
if [ "$decision" != 0 ]; then
  echo "decide_5k: DO NOT SHIP (significantly below the shipped release with the break-away)"; exit "$decision"
fi
echo "decide_5k: SHIP (not significantly below the shipped release with the break-away)"
if [ -n "$TRAIN_FILES" ]; then
  if [ -f .git/device_trip_active ]; then
    echo "decide_5k: the device trip is still prepared: run bash experiments/device_trip.sh restore first" >&2; exit 2
  fi
  if ! ls "$TRAIN_FILES"/fine-*.safetensors > /dev/null 2>&1 || [ ! -f "$TRAIN_FILES/release.json" ]; then
    echo "decide_5k: no release.json and fine-*.safetensors in $TRAIN_FILES (the train call's files)" >&2; exit 2
  fi
  rm -f assets/checkpoints/fine-*.safetensors
  cp "$TRAIN_FILES"/release.json "$TRAIN_FILES"/fine-*.safetensors assets/checkpoints/
  chmod 644 assets/checkpoints/release.json assets/checkpoints/fine-*.safetensors  # files_at is read-only
  $PYTHON -c "from vidbot_jax.pretrained import load_release; load_release('assets/checkpoints'); print('loads')"
  du -sh assets/checkpoints; ls -la assets/checkpoints
fi
exit 0
